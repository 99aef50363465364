"""SerialLink health under reply loss, on the emulated boards (no ROS): a fault needs
``fault_after_misses`` consecutive unanswered requests; the event log is safe to read while
other threads append to it."""

import threading

import pytest

from mannequin.hardware import protocol as P
from mannequin.hardware.config import load_config
from mannequin.hardware.drivers import ERROR, OK, WARN, DeviceTimeout, SerialLink, link_from_config
from mannequin.hardware.emulator import EmulatedRobot


@pytest.fixture
def robot(tmp_path):
    r = EmulatedRobot(load_config(), link_dir=str(tmp_path)).start()
    yield r
    r.close()


def test_a_fault_needs_n_consecutive_misses(robot):
    dev = robot.devices["actuators_a"]
    link = SerialLink(dev.device, timeout_s=0.03, retries=0, fault_after_misses=3, health_window_s=60.0)
    link.open()
    dev.drop_prob = 1.0
    levels = []
    for _ in range(3):
        with pytest.raises(DeviceTimeout):
            link.request(P.Cmd.READ_STATE)
        levels.append(link.health().level)
    assert levels == [WARN, WARN, ERROR]
    assert link.health().values["misses_in_row"] == 3 and "no reply to READ_STATE" in link.health().message
    dev.drop_prob = 0.0
    link.request(P.Cmd.READ_STATE)  # one answer ends the run of misses
    h = link.health()
    assert h.level == WARN and h.values["misses_in_row"] == 0  # the misses stay visible in the window
    link.close()


def test_one_miss_is_a_fault_by_default_and_config_sets_n(robot):
    dev = robot.devices["actuators_a"]
    link = SerialLink(dev.device, timeout_s=0.03, retries=0)
    link.open()
    dev.drop_prob = 1.0
    with pytest.raises(DeviceTimeout):
        link.request(P.Cmd.READ_STATE)
    assert link.health().level == ERROR
    link.close()
    cfg = robot.board_config()
    assert link_from_config(cfg["boards"]["actuators_a"], {"fault_after_misses": 4}).fault_after_misses == 4
    with pytest.raises(ValueError, match="fault_after_misses"):
        SerialLink(dev.device, fault_after_misses=0)


def test_health_reads_while_requests_append_events(robot):
    """The diagnostics thread reads the event log while request threads append to it
    (it raised 'deque mutated during iteration' under reply loss)."""
    dev = robot.devices["actuators_a"]
    link = SerialLink(dev.device, timeout_s=0.005, retries=1, fault_after_misses=1000, slow_reply_warn_s=0.0)
    link.open()
    dev.drop_prob = 0.5
    stop, errors = threading.Event(), []

    def requests():
        while not stop.is_set():
            try:
                link.request(P.Cmd.READ_STATE)
            except DeviceTimeout:
                pass
            except Exception as exc:  # noqa: BLE001 - what the test looks for
                errors.append(exc)

    t = threading.Thread(target=requests)
    t.start()
    try:
        for _ in range(6000):  # the unlocked log raised within ~2500 reads here
            h = link.health()
            assert h.level in (OK, WARN, ERROR)
    finally:
        stop.set()
        t.join(5)
    link.close()
    assert not errors
    assert link.recent("retry") > 0 or link.recent("timeout") > 0
