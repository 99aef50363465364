"""SerialLink health under reply loss, on the emulated boards (no ROS): a fault needs
``fault_after_misses`` consecutive unanswered requests; the event log is safe to read while
other threads append to it."""

import threading

import pytest

from mannequin.hardware import protocol as P
from mannequin.hardware.config import load_config
from mannequin.hardware.drivers import ERROR, OK, WARN, DeviceTimeout, SerialLink, link_from_config
from mannequin.simulation.emulator import EmulatedRobot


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
    assert link_from_config(cfg["boards"]["actuators_a"], {"timeout_max_s": 0.4}).reply_timeout.max_s == 0.4
    for bad in (0.01, float("nan")):  # below timeout_s, not a number
        with pytest.raises(ValueError, match="timeout_max_s must be >= timeout_s"):
            link_from_config(cfg["boards"]["actuators_a"], {"timeout_s": 0.05, "timeout_max_s": bad})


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


def test_reply_timeout_follows_rfc_6298():
    """SRTT/RTTVAR by hand for three samples; clamped to [min, max]; before a sample the floor."""
    from mannequin.hardware.reply_timeout import ReplyTimeout

    rt = ReplyTimeout(0.001, 1.0, granularity_s=0.0)
    assert rt.seconds == 0.001
    rt.sample(0.040)
    assert rt.srtt_s == pytest.approx(0.040) and rt.rttvar_s == pytest.approx(0.020)
    assert rt.seconds == pytest.approx(0.040 + 4 * 0.020)
    rt.sample(0.020)  # RTTVAR = 3/4 0.02 + 1/4 |0.04 - 0.02|; SRTT = 7/8 0.04 + 1/8 0.02
    var, srtt = 0.75 * 0.020 + 0.25 * 0.020, 0.875 * 0.040 + 0.125 * 0.020
    assert rt.rttvar_s == pytest.approx(var) and rt.srtt_s == pytest.approx(srtt)
    rt.sample(0.100)
    var, srtt = 0.75 * var + 0.25 * abs(srtt - 0.100), 0.875 * srtt + 0.125 * 0.100
    assert rt.seconds == pytest.approx(srtt + 4 * var)
    assert ReplyTimeout(0.05, 0.2).seconds == 0.05
    slow = ReplyTimeout(0.05, 0.2)
    slow.sample(0.5)
    assert slow.seconds == 0.2  # the ceiling
    fast = ReplyTimeout(0.05, 0.2)
    fast.sample(0.001)
    assert fast.seconds == 0.05  # the floor
    backed = ReplyTimeout(0.05, 0.3)
    backed.expired()
    assert backed.seconds == pytest.approx(0.1)
    backed.expired()
    backed.expired()
    assert backed.seconds == pytest.approx(0.3)  # doubled up to the ceiling
    backed.sample(0.01)
    assert backed.seconds == pytest.approx(0.05)  # a sample recomputes it (floored)
    for bad in ((0.0, 1.0), (0.2, 0.1), (0.05, float("inf"))):
        with pytest.raises(ValueError):
            ReplyTimeout(*bad)


def test_a_board_that_slows_down_is_waited_for_not_called_lost(robot):
    """Replies 60 ms late: a fixed 30 ms timeout loses them all; one learned from the replies
    (floor 30 ms, ceiling 0.5 s, doubled after an expiry) catches up and answers them."""
    dev = robot.devices["actuators_a"]
    fixed = SerialLink(dev.device, timeout_s=0.03, retries=0, fault_after_misses=1000)
    fixed.open()
    dev.delay_s = 0.06
    lost = 0
    for _ in range(5):
        try:
            fixed.request(P.Cmd.READ_STATE)
        except DeviceTimeout:
            lost += 1
    fixed.close()
    assert lost == 5
    dev.delay_s = 0.0
    link = SerialLink(dev.device, timeout_s=0.03, retries=1, fault_after_misses=1000, timeout_max_s=0.5)
    link.open()
    for _ in range(5):
        link.request(P.Cmd.READ_STATE)
    # learned from the fast replies (about 1 ms idle, more on a loaded machine): below the
    # 60 ms the board is about to take, so the first slow replies expire and are learned from
    slow_s = 0.06
    assert link.reply_timeout.srtt_s is not None and link.reply_timeout.srtt_s < 0.03
    assert link.reply_timeout.seconds < slow_s
    dev.delay_s = slow_s
    answered = 0
    for _ in range(20):
        try:
            link.request(P.Cmd.READ_STATE)
            answered += 1
        except DeviceTimeout:
            pass
    assert answered >= 18, answered
    assert link.reply_timeout.seconds > slow_s
    assert link.health().values["reply_timeout_ms"] > 1e3 * slow_s
    link.close()
