"""Drivers against the firmware emulator over real pyserial on ptys, with injected faults.

Every test ends by checking, on the emulator side, that no frame beyond a limit was ever
received (``robot.violations() == []``), except the one test that sends such a frame raw
to prove the check works.
"""

import time

import numpy as np
import pytest
import serial

from mannequin.config import node_parameters
from mannequin.hardware import protocol as P
from mannequin.hardware.config import load_config
from mannequin.hardware.drivers import (
    ERROR,
    OK,
    WARN,
    DeviceDisconnected,
    DeviceRejected,
    LimitError,
    SerialLink,
    boards_from_config,
)
from mannequin.hardware.supervisor import FAULT, REACHED, TIMEOUT, JammingSystem, MotionGroup, run_move
from mannequin.simulation.emulator import EmulatedRobot

# fast emulator + short supervision windows keep the whole file within a few seconds
FAST = {
    "emulator": {
        "actuator": {"speed_m_s": 0.1, "accel_m_s2": 5.0},
        "stepper": {"speed_m_s": 0.2, "accel_m_s2": 5.0},
        "pneumatic": {"bar_tau_s": 0.08, "vent_tau_s": 0.05, "pump_tau_s": 0.05},
    },
    # reply timeout and slow-reply threshold well above the loaded-machine p99 (~16 ms) so
    # that OK means OK; faults below are sized against these numbers
    # one unanswered request (after its retries) is a fault here: the level tests time one request
    "serial": {
        "fault_after_misses": 1,
        "timeout_s": 0.06,
        "retries": 5,
        "backoff_initial_s": 0.05,
        "backoff_max_s": 0.2,
        "firmware_watchdog_s": 0.3,
        "slow_reply_warn_s": 0.035,
        "health_window_s": 0.3,
    },
}
#: the actuator driver's settings (config/actuator_driver.yaml) with short stuck detection
ACTUATOR_DRIVER = {
    **node_parameters("actuator_driver.yaml", "actuator_driver"),
    "stuck_timeout_s": 0.15,
    "stuck_min_speed_m_s": 0.002,
}
STEPPER_DRIVER = node_parameters("stepper_driver.yaml", "stepper_driver")


@pytest.fixture
def robot(tmp_path):
    cfg = load_config(overrides=FAST)
    r = EmulatedRobot(cfg, link_dir=str(tmp_path)).start()
    yield r
    r.close()
    assert r.violations() == []


def actuators(robot):
    c = robot.board_config()
    g = MotionGroup(boards_from_config(c, "actuator", ACTUATOR_DRIVER))
    g.open()
    return g


def steppers(robot):
    c = robot.board_config()
    g = MotionGroup(boards_from_config(c, "stepper", STEPPER_DRIVER))
    g.open()
    return g


def spin(group, seconds, period=0.01):
    t0 = time.monotonic()
    levels = []
    while time.monotonic() - t0 < seconds:
        levels.append(group.poll().level)
        time.sleep(period)
    return levels


def poll_until(group, predicate, timeout, period=0.01):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        h = group.poll()
        if predicate(h):
            return h
        time.sleep(period)
    raise AssertionError(f"condition not met within {timeout} s; last health {group.poll()}")


def test_all_actuators_reach_targets_within_tolerance(robot):
    g = actuators(robot)
    targets = np.linspace(0.0, 0.020, 27)
    tr = run_move(g, None, targets, 0.0003, 3.0)
    assert tr.outcome == REACHED, tr.message
    truth = np.concatenate([robot.devices[n].fw.x for n in ("actuators_a", "actuators_b")])
    # the emulator's true rod positions, not just the noisy potentiometer readings
    np.testing.assert_allclose(truth, targets, atol=0.0003 + 1e-9)
    poll_until(g, lambda h: h.level == OK, 2.0)
    g.close()


def test_version_handshake_checks_board_type(robot, tmp_path):
    c = robot.board_config()
    b = boards_from_config(c, "actuator")[0]
    b.link.device = robot.devices["steppers"].device  # wrong board on this port
    with pytest.raises(DeviceDisconnected, match="type 2, expected 1"):
        b.open()
    assert b.health().level == ERROR


def test_limits_enforced_before_sending(robot):
    g = actuators(robot)
    fw = robot.devices["actuators_a"].fw
    n_before = len(fw.received)
    bad = [np.full(27, 0.0201), np.full(27, -1e-4), np.full(27, np.nan)]
    for cmd in bad:
        with pytest.raises(LimitError):
            g.set_targets(cmd)
    with pytest.raises(LimitError, match="force limit"):
        g.boards[0].set_targets(np.zeros(16), force_limit_n=30.5)
    with pytest.raises(LimitError, match="positions for"):
        g.set_targets(np.zeros(26))
    with pytest.raises(LimitError, match="unknown joint"):
        g.set_targets([0.01], names=["patch_99"])
    # a mixed command: one bad value on board b refuses the whole command, board a included
    mixed = np.full(27, 0.01)
    mixed[-1] = 0.03
    with pytest.raises(LimitError, match="patch_27"):
        g.set_targets(mixed)
    assert len(fw.received) == n_before
    s = steppers(robot)
    with pytest.raises(LimitError):
        s.set_targets([0.0, 0.0701])
    jam = JammingSystem(boards_from_config(robot.board_config(), "pneumatic")[0])
    jam.open()
    for p in (-80001.0, 1.0, np.inf):
        with pytest.raises(LimitError):
            jam.set(p)
    with pytest.raises(LimitError, match="pump"):
        jam.board.set_supply(800001.0, -80000.0)
    with pytest.raises(LimitError, match="regulator"):
        jam.board.set_supply(600000.0, -90000.0)


def test_emulator_flags_and_rejects_an_over_limit_frame(tmp_path):
    cfg = load_config(overrides=FAST)
    with EmulatedRobot(cfg, link_dir=str(tmp_path)) as r:
        link = SerialLink(r.devices["actuators_a"].device, timeout_s=0.1)
        link.open()
        raw = P.encode_targets([0], [20001], [30000])  # 1 um beyond the stroke
        with pytest.raises(DeviceRejected, match="OUT_OF_RANGE"):
            link.request(P.Cmd.SET_TARGETS, raw)
        v = r.violations()
        assert len(v) == 1 and v[0][0] == "actuators_a" and "stroke" in v[0][1].reason
        assert r.devices["actuators_a"].fw.target[0] == 0.0  # refused: nothing moved
        link.close()


def test_retried_request_is_not_executed_twice(robot):
    fw = robot.devices["steppers"].fw
    link = SerialLink(robot.devices["steppers"].device, timeout_s=0.1)
    link.open()
    wire = P.encode_frame(P.Frame(42, P.Cmd.HOME, P.encode_u32(0)))
    link.port.write(wire)
    link.port.write(wire)  # same seq + cmd: a retry
    time.sleep(0.05)
    homes = [f for _, f in fw.received if f.cmd == P.Cmd.HOME]
    assert len(homes) == 2
    assert fw._last_reply.seq == 42  # answered from the cache the second time
    link.close()


def test_unplug_stops_motion_and_driver_reconnects_by_itself(robot):
    g = actuators(robot)
    dev = robot.devices["actuators_a"]
    dev.fw.speed = 0.01  # a 2 s move, so the 0.3 s firmware watchdog acts mid-way
    g.set_targets(np.full(27, 0.020))
    time.sleep(0.05)
    dev.unplug()
    h = poll_until(g, lambda h: h.level == ERROR, 1.0)
    assert "disconnected" in h.message
    # nobody can reach the board now: its firmware watchdog must stop the rods
    time.sleep(0.3 + 0.05)
    x0 = dev.fw.x.copy()
    time.sleep(0.1)
    np.testing.assert_array_equal(dev.fw.x, x0)
    assert dev.fw.watchdog_trips >= 1 and np.all(x0 < 0.020)
    assert not g.moving
    dev.replug()
    poll_until(g, lambda h: h.level == OK, 2.0)
    assert g.boards[0].link.reconnects >= 1
    tr = run_move(g, None, np.full(27, 0.015), 0.0003, 3.0)
    assert tr.outcome == REACHED, tr.message


def test_reconnect_holds_instead_of_resuming_old_motion(robot):
    g = actuators(robot)
    dev = robot.devices["actuators_a"]
    dev.fw.speed = 0.01
    g.set_targets(np.full(27, 0.020))
    time.sleep(0.05)
    dev.unplug()
    dev.fw.watchdog_s = 0.0  # the board's own watchdog does not save us this time
    poll_until(g, lambda h: h.level == ERROR, 1.0)
    dev.replug()
    poll_until(g, lambda h: h.level == OK, 2.0)
    time.sleep(0.05)
    np.testing.assert_allclose(dev.fw.target, dev.fw.x)  # holding, not resuming the old goal
    assert dev.fw.x.max() < 0.010


def test_backoff_doubles_up_to_max(tmp_path):
    now = [0.0]
    link = SerialLink(str(tmp_path / "absent"), backoff_initial_s=0.1, backoff_max_s=0.4, clock=lambda: now[0])
    waits = []
    for _ in range(5):
        assert not link.ensure_open()
        waits.append(round(link.next_attempt - now[0], 9))
        now[0] = link.next_attempt
    assert waits == [0.1, 0.2, 0.4, 0.4, 0.4]
    now[0] -= 0.01  # before the next attempt time: no attempt, no new failure
    failures = link.failures_in_row
    assert not link.ensure_open() and link.failures_in_row == failures


# WARN cases: p = 0.2 per reply gives a retry within ~25 polls with probability 1 - 0.8^25 > 99.6 %,
# while all 6 attempts of one request fail with probability 0.2^6 = 6e-5 (< 0.2 % over 25 polls)
@pytest.mark.parametrize(
    "fault,value,level",
    [
        ("garble_prob", 1.0, ERROR),
        ("drop_prob", 1.0, ERROR),
        ("delay_s", 0.6, ERROR),
        ("garble_prob", 0.2, WARN),
        ("drop_prob", 0.2, WARN),
        ("delay_s", 0.045, WARN),
    ],
)
def test_link_faults_give_expected_level(robot, fault, value, level):
    g = actuators(robot)
    dev = robot.devices["actuators_a"]
    dev.fw.speed = 0.02  # 1 s move: still moving when the fault shows
    spin(g, 0.05)
    g.set_targets(np.full(27, 0.020))
    setattr(dev, fault, value)
    levels = spin(g, 0.35 if level == WARN else 0.8)  # ERROR: 6 attempts x 60 ms must fail first
    assert max(levels) == level
    if level == ERROR:
        # the STOP reached the board (host->board direction works): motion stopped
        assert not g.moving and "fault" in g.last_stop_reason
        time.sleep(0.05)
        np.testing.assert_allclose(dev.fw.target, dev.fw.x)
        assert np.all(dev.fw.x < 0.020 - 1e-4)
    dev.clear_faults()
    poll_until(g, lambda h: h.level == OK, 2.0)
    tr = run_move(g, None, np.full(27, 0.010), 0.0003, 3.0)
    assert tr.outcome == REACHED, tr.message


def test_stuck_actuator_is_detected_and_stops_motion(robot):
    g = actuators(robot)
    fw = robot.devices["actuators_a"].fw
    fw.stuck[4] = True
    tr = run_move(g, None, np.full(27, 0.012), 0.0003, 3.0)
    assert tr.outcome == FAULT and "patch_05" in tr.message and "stuck" in tr.message
    assert not g.moving
    np.testing.assert_allclose(fw.target, fw.x)
    fw.stuck[4] = False
    poll_until(g, lambda h: h.level == OK, 2.0)
    assert run_move(g, None, np.full(27, 0.012), 0.0003, 3.0).outcome == REACHED


def test_stall_above_thrust_limit(robot):
    g = actuators(robot)
    fw = robot.devices["actuators_b"].fw
    fw.ext_load_n[2] = 28.0  # + 500 N/m x 0.01 m = 33 N > 30 N near 10 mm
    tr = run_move(g, None, np.full(27, 0.015), 0.0003, 3.0)
    assert tr.outcome == FAULT and "stall" in tr.message and "patch_19" in tr.message
    # the stalled rod stopped where the load reached 30 N: x = (30 - 28) / 500 = 4 mm
    assert fw.x[2] == pytest.approx(0.004, abs=0.0003)
    fw.ext_load_n[2] = 0.0
    assert run_move(g, None, np.full(27, 0.015), 0.0003, 3.0).outcome == REACHED


def test_move_timeout_stops_motion(robot):
    g = actuators(robot)
    tr = run_move(g, None, np.full(27, 0.02), 0.0003, 0.05)
    assert tr.outcome == TIMEOUT
    fw = robot.devices["actuators_a"].fw
    time.sleep(0.05)
    np.testing.assert_allclose(fw.target, fw.x)


def test_command_watchdog_stops_stale_commands(robot):
    g = actuators(robot)
    robot.devices["actuators_a"].fw.speed = 0.02
    g.command_timeout_s = 0.05
    g.set_targets(np.full(27, 0.02))
    spin(g, 0.15)
    assert g.watchdog_trips == 1 and not g.moving
    fw = robot.devices["actuators_a"].fw
    assert np.all(fw.x < 0.02 - 1e-3)


def test_platforms_home_then_reach_targets(robot):
    s = steppers(robot)
    fw = robot.devices["steppers"].fw
    with pytest.raises(DeviceRejected, match="NOT_HOMED"):
        s.set_targets([0.01, 0.01])
    assert s.poll().level == ERROR  # a rejected command is reported
    assert s.home(timeout_s=2.0)
    tr = run_move(s, None, [0.030, 0.0655], 0.0002, 3.0)
    assert tr.outcome == REACHED, tr.message
    poll_until(s, lambda h: not s.boards[0].last.has(P.Flag.MOVING).any(), 1.0)
    # 10 um steps: the step counter and the true carriage agree without overload
    np.testing.assert_allclose(fw.true_x, [0.030, 0.0655], atol=1e-5 + 1e-12)
    assert fw.step_m == pytest.approx(0.002 * 1.8 / 360)
    poll_until(s, lambda h: h.level == OK, 2.0)


def test_stepper_overload_misses_steps_and_faults(robot):
    s = steppers(robot)
    fw = robot.devices["steppers"].fw
    assert s.home(timeout_s=2.0)
    # capacity 2 pi T eta / lead = 2 pi 0.45 0.3 / 0.002 = 424 N; 450 N + friction overloads
    assert fw.capacity_n == pytest.approx(2 * np.pi * 0.45 * 0.3 / 0.002)
    fw.ext_load_n[0] = 450.0
    tr = run_move(s, None, [0.03, 0.03], 0.0002, 3.0)
    assert tr.outcome == FAULT and "platform_left" in tr.message
    assert fw.missed_steps[0] >= fw.stall_detect_steps and fw.missed_steps[1] == 0
    # open loop: the counter says the carriage moved, the carriage did not
    assert fw.true_x[0] == pytest.approx(0.0)
    assert s.boards[0].last.position_m[0] > 0


def test_jamming_reaches_setpoint_and_reports_settle_time(robot):
    board = boards_from_config(robot.board_config(), "pneumatic")[0]
    jam = JammingSystem(board, tolerance_pa=2000.0, settle_timeout_s=2.0)
    jam.open()
    jam.start()
    idx = jam.set(-80000.0, ["patch_01_a", "patch_27_b"])
    st = jam.wait(idx, 2.0, period_s=0.01)
    # first-order response toward -80 kPa: within 2 kPa after tau ln(40); tau = 0.08 s here,
    # plus the time the pump needs to give the ejector -80 kPa (tau_pump = 0.05 s)
    assert np.all(np.isfinite(st)) and np.all(st < 0.08 * np.log(40) + 0.25)
    assert jam.jammed()[idx].all() and not jam.jammed()[1]
    jam.set(0.0, ["patch_01_a", "patch_27_b"])
    st = jam.wait(idx, 2.0, period_s=0.01)
    assert np.all(np.isfinite(st)) and not jam.jammed().any()
    poll_until(jam, lambda h: h.level == OK, 2.0)
    jam.set(-50000.0)
    jam.vent_all()
    assert robot.devices["pneumatics"].fw.pump_sp == 0.0
    assert np.all(robot.devices["pneumatics"].fw.valve == P.Valve.VENT)


def test_leaking_bar_warns(robot):
    board = boards_from_config(robot.board_config(), "pneumatic")[0]
    jam = JammingSystem(board, tolerance_pa=2000.0, leak_warn_s=0.1, settle_timeout_s=1.0)
    jam.open()
    idx = jam.set(-80000.0, ["patch_03_a"])
    jam.wait(idx, 10.0, period_s=0.01)  # generous: timing under CPU load
    poll_until(jam, lambda h: h.level == OK, 10.0)
    robot.devices["pneumatics"].fw.leak_tau[idx] = 0.05  # bar can no longer hold vacuum
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.4:
        h = jam.poll()
        time.sleep(0.01)
    assert h.level == WARN and "leak" in h.message and "patch_03_a" in h.message


def test_pneumatic_unplug_vents_by_watchdog_and_recovers(robot):
    board = boards_from_config(robot.board_config(), "pneumatic")[0]
    jam = JammingSystem(board)
    jam.open()
    jam.set(-60000.0, ["patch_02_a"])
    dev = robot.devices["pneumatics"]
    dev.unplug()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:
        h = jam.poll()
        time.sleep(0.01)
    assert h.level == ERROR and "disconnected" in h.message
    assert dev.fw.pump_sp == 0.0 and dev.fw.valve[1] == P.Valve.VENT  # firmware watchdog STOP
    dev.replug()
    poll_until(jam, lambda h: h.level == OK, 2.0)


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="timeout_s"):
        SerialLink("/dev/null", timeout_s=0)
    with pytest.raises(ValueError, match="backoff"):
        SerialLink("/dev/null", backoff_initial_s=1.0, backoff_max_s=0.5)
    with pytest.raises(ValueError, match="at least one board"):
        MotionGroup([])
    with pytest.raises(ValueError, match="board 'x' has unknown type"):
        from mannequin.hardware.config import validate

        validate({"boards": {"x": {"type": "laser", "device": "/dev/null"}}})
    # a driver's settings left in hardware.yaml would be ignored: refused, naming their file
    with pytest.raises(ValueError, match="unknown section.*actuator_driver.*config/actuator_driver.yaml"):
        load_config(overrides={"actuator_driver": {"state_rate_hz": 50.0}})


def test_pyserial_sees_vanished_device(robot):
    dev = robot.devices["steppers"]
    port = serial.Serial(dev.device, 1000000, timeout=0.05)
    dev.unplug()
    with pytest.raises((serial.SerialException, OSError)):
        port.write(P.encode_frame(P.Frame(1, P.Cmd.GET_VERSION)))
        port.read(10)
    port.close()
    import os

    assert not os.path.exists(dev.link_path)


def test_percentile_of_sorted_matches_numpy():
    from mannequin.hardware.drivers import percentile_of_sorted

    rng = np.random.default_rng(3)
    for n in (1, 2, 5, 256):
        x = sorted(rng.exponential(0.01, n))
        for q in (0.0, 50.0, 99.0, 100.0):
            assert percentile_of_sorted(x, q) == pytest.approx(np.percentile(x, q), rel=1e-12, abs=0.0)
