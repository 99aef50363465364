"""Firmware emulator physics against analytic solutions, driven with explicit clock times
(no pty, no thread), and the hardware config loader."""

import itertools

import numpy as np
import pytest
import yaml

from mannequin.hardware import protocol as P
from mannequin.hardware.config import bar_names_from_robot, derive_bar_names, load_config, validate
from mannequin.simulation.emulator import ActuatorFirmware, PneumaticFirmware, StepperFirmware

CFG = load_config()
LIM = CFG["limits"]


_SEQ = itertools.count(1)


def req(fw, cmd, payload=b"", now=0.0):
    """One request frame to the firmware, with the next sequence number (mod 256)."""
    return fw.handle(P.Frame(next(_SEQ) & 0xFF, int(cmd), payload), now)


def actuator(**over):
    params = {**CFG["emulator"]["actuator"], **over}
    return ActuatorFirmware(3, params, LIM, now=0.0, seed=3)


def test_actuator_trapezoidal_move_matches_analytic_profile():
    v, a = 0.010, 0.1
    fw = actuator(speed_m_s=v, accel_m_s2=a, pot_noise_m=0.0)
    req(fw, P.Cmd.SET_TARGETS, P.encode_targets([0, 1, 2], [20000, 1000, 0], [30000] * 3))
    # 20 mm: accelerate v/a = 0.1 s (0.5 mm), cruise, decelerate: total d/v + v/a = 2.1 s
    for t, expected in ((0.05, 0.5 * a * 0.05**2), (1.0, 0.5 * a * 0.1**2 + v * 0.9), (2.1, 0.020)):
        fw.step(t)
        assert fw.x[0] == pytest.approx(expected, abs=2e-5)
    # 1 mm is too short to cruise: triangular profile, t = 2 sqrt(d / a) = 0.2 s
    assert fw.x[1] == pytest.approx(0.001, abs=1e-6)
    assert abs(fw.v).max() <= v + 1e-12
    fw.step(2.5)
    assert fw.x[0] == 0.020 and fw.v[0] == 0.0


def test_potentiometer_quantisation_and_noise():
    fw = actuator(pot_noise_m=2e-5, adc_bits=10)
    fw.x[:] = [0.0, 0.0123, 0.020]
    fw.target[:] = fw.x
    lsb = 0.020 / 1023
    reads = np.array([P.decode_state(req(fw, P.Cmd.READ_STATE).payload).position_um for _ in range(600)]) * 1e-6
    # every reading sits on the ADC grid (1 um wire resolution) and inside the stroke
    np.testing.assert_allclose(reads / lsb, np.round(reads / lsb), atol=1e-6 / lsb)
    assert reads.min() >= 0.0 and reads.max() <= 0.020
    # mid-stroke: mean unbiased, spread = noise and quantisation, sigma^2 + lsb^2 / 12
    mid = reads[:, 1]
    assert mid.mean() == pytest.approx(0.0123, abs=3 * np.sqrt(2e-5**2 + lsb**2 / 12) / np.sqrt(600) + 1e-6)
    assert mid.std() == pytest.approx(np.sqrt(2e-5**2 + lsb**2 / 12), rel=0.15)


def test_actuator_stall_threshold_and_flags():
    fw = actuator(load_stiffness_n_m=500.0, pot_noise_m=0.0)
    fw.ext_load_n[:] = [0.0, 25.0, 0.0]
    req(fw, P.Cmd.SET_TARGETS, P.encode_targets([0, 1, 2], [20000, 20000, 20000], [30000, 30000, 8000]))
    fw.step(5.0)
    st = P.decode_state(req(fw, P.Cmd.READ_STATE, now=5.0).payload)
    # channel 0: 10 N at 20 mm < 30 N -> reaches the end; channel 1: 25 + 500 x = 30 -> x = 10 mm;
    # channel 2: force limit 8 N set in the command: 500 x = 8 -> x = 16 mm
    assert fw.x[0] == pytest.approx(0.020)
    assert fw.x[1] == pytest.approx(0.010, abs=1e-4) and fw.x[2] == pytest.approx(0.016, abs=1e-4)
    flags = st.flags
    assert flags[0] & P.Flag.AT_MAX and not flags[0] & P.Flag.STALL
    assert flags[1] & P.Flag.STALL and flags[2] & P.Flag.STALL
    assert st.load_mn[1] == pytest.approx(30000, abs=1000)


def test_firmware_rejects_over_limit_and_records_violation():
    fw = actuator()
    r = req(fw, P.Cmd.SET_TARGETS, P.encode_targets([0], [10000], [30001]))
    assert r.is_error and P.decode_error(r.payload) == (P.Cmd.SET_TARGETS, P.ErrorCode.OUT_OF_RANGE)
    assert len(fw.violations) == 1 and "force limit" in fw.violations[0].reason
    r = req(fw, P.Cmd.SET_TARGETS, P.encode_targets([3], [0], [0]))
    assert P.decode_error(r.payload)[1] == P.ErrorCode.BAD_CHANNEL
    assert P.decode_error(req(fw, P.Cmd.SET_PRESSURE, b"").payload)[1] == P.ErrorCode.UNSUPPORTED
    assert P.decode_error(req(fw, 0x42).payload)[1] == P.ErrorCode.UNKNOWN_COMMAND
    assert P.decode_error(req(fw, P.Cmd.SET_TARGETS, b"\x01\x00").payload)[1] == P.ErrorCode.BAD_LENGTH
    assert len(fw.violations) == 1


def test_firmware_watchdog_stops_motion():
    fw = actuator(speed_m_s=0.01)
    req(fw, P.Cmd.SET_WATCHDOG, P.encode_u32(200))
    req(fw, P.Cmd.SET_TARGETS, P.encode_targets([0], [20000], [30000]), now=0.0)
    fw.tick(0.1)
    assert fw.target[0] == 0.020
    fw.tick(0.25)  # 250 ms without a request > 200 ms
    assert fw.watchdog_trips == 1 and fw.target[0] == fw.x[0] < 0.003


def test_stepper_steps_lead_and_missed_steps():
    params = {**CFG["emulator"]["stepper"], "initial_position_m": 0.0}
    fw = StepperFirmware(2, params, LIM, now=0.0)
    step = 0.002 * 1.8 / 360
    assert fw.step_m == pytest.approx(step)
    assert (
        P.decode_error(req(fw, P.Cmd.SET_TARGETS, P.encode_targets([0], [1000], [100000])).payload)[1]
        == P.ErrorCode.NOT_HOMED
    )
    req(fw, P.Cmd.HOME, P.encode_u32(0))
    fw.step(0.01)
    assert fw.homed.all()
    req(fw, P.Cmd.SET_TARGETS, P.encode_targets([0, 1], [12345, 12345], [400000, 400000]), now=0.01)
    fw.ext_load_n[1] = 500.0  # > 2 pi 0.45 0.3 / 0.002 = 424 N
    fw.step(3.0)
    st = P.decode_state(req(fw, P.Cmd.READ_STATE, now=3.0).payload)
    # target rounded to whole steps: 12345 um -> 1234 or 1235 steps of 10 um
    assert st.position_um[0] in (12340, 12350) and fw.true_x[0] == pytest.approx(st.position_um[0] * 1e-6)
    assert st.flags[1] & P.Flag.STALL and fw.missed_steps[1] == fw.stall_detect_steps
    assert fw.true_x[1] == 0.0 and st.position_um[1] == fw.stall_detect_steps * 10


def test_bar_first_order_response_reaches_minus_80_kpa_in_about_2_s():
    params = dict(CFG["emulator"]["pneumatic"])
    fw = PneumaticFirmware(4, params, LIM, now=0.0)
    req(fw, P.Cmd.SET_SUPPLY, P.encode_supply(600000, -80000), now=0.0)
    fw.step(5.0)  # supply up: line at the regulator's -80 kPa
    assert fw.p_line == -80000.0 and fw.p_supply == pytest.approx(600000, rel=1e-6)
    req(fw, P.Cmd.SET_VALVES, P.encode_channel_values([0], [P.Valve.VACUUM], wide=False), now=5.0)
    tau, leak = params["bar_tau_s"], params["leak_tau_s"]
    rate = 1 / tau + 1 / leak
    for t in (0.3, 1.0, 2.0):
        fw.step(5.0 + t)
        # dp/dt = (p_line - p)/tau - p/tau_leak from 0: p = p_inf (1 - exp(-rate t))
        p_inf = -80000.0 * (1 / tau) / rate
        assert fw.p[0] == pytest.approx(p_inf * (1 - np.exp(-rate * t)), rel=1e-9)
    # paper: about 2 s to -80 kPa; here within 2 kPa at tau ln(40) ~= 2.03 s
    assert tau * np.log(40) == pytest.approx(2.0, abs=0.1)


def test_bar_closed_loop_holds_band_and_leak_pulls_it_out():
    params = dict(CFG["emulator"]["pneumatic"])
    fw = PneumaticFirmware(2, params, LIM, now=0.0)
    req(fw, P.Cmd.SET_SUPPLY, P.encode_supply(600000, -80000))
    fw.step(3.0)  # supply settled first: the closed loop must still start from rest
    req(fw, P.Cmd.SET_PRESSURE, P.encode_channel_values([0, 1], [-40000, -40000], wide=True), now=3.0)
    fw.step(6.0)
    band = params["band_pa"]
    assert abs(fw.p[0] + 40000) <= band and abs(fw.p[1] + 40000) <= band
    fw.leak_tau[1] = 0.05  # strong leak: vacuum valve open can only reach p_inf
    fw.step(8.0)
    p_inf = -80000 * (1 / params["bar_tau_s"]) / (1 / params["bar_tau_s"] + 1 / 0.05)
    assert fw.p[1] == pytest.approx(p_inf, rel=1e-3) and fw.valve[1] == P.Valve.VACUUM
    assert abs(fw.p[0] + 40000) <= band
    ps = P.decode_pressures(req(fw, P.Cmd.READ_PRESSURES, now=8.0).payload)
    assert ps.flags[0] & P.PFlag.IN_BAND and not ps.flags[1] & P.PFlag.IN_BAND
    # STOP: pump off, all vented
    req(fw, P.Cmd.STOP, now=8.0)
    fw.step(10.0)
    assert fw.pump_sp == 0.0 and np.all(np.abs(fw.p) < 100.0)
    for bad in (P.encode_supply(800001, -80000), P.encode_supply(0, -80001)):
        assert req(fw, P.Cmd.SET_SUPPLY, bad).is_error
    assert req(fw, P.Cmd.SET_PRESSURE, P.encode_channel_values([0], [-80001], wide=True)).is_error
    assert len(fw.violations) == 3


def test_config_bar_names_and_validation(tmp_path):
    assert len(derive_bar_names(["a", "b"])) == 54 and derive_bar_names(["a"])[26] == "patch_27_a"
    robot = tmp_path / "robot.yaml"
    robot.write_text(yaml.safe_dump({"patches": [{"name": "patch_01", "bars": ["b1", {"name": "b2"}]}]}))
    assert bar_names_from_robot(robot) == ["b1", "b2"]
    robot.write_text(yaml.safe_dump({"jamming_bars": ["x", "y", "z"]}))
    cfg = load_config(robot_yaml=robot)
    assert cfg["boards"]["pneumatics"]["bars"] == ["x", "y", "z"]
    assert bar_names_from_robot(tmp_path / "absent.yaml") is None
    with pytest.raises(ValueError, match="not found"):
        load_config(tmp_path / "nope.yaml")
    c = load_config()
    c["boards"]["actuators_b"]["joints"] = c["boards"]["actuators_b"]["joints"][:-1]
    with pytest.raises(ValueError, match="patch_01..patch_27"):
        validate(c)
    c = load_config()
    c["boards"]["actuators_b"]["joints"].append("patch_01")
    with pytest.raises(ValueError, match="patch_01"):
        validate(c)
    assert "{user}" not in load_config()["boards"]["steppers"]["device"]


def test_the_robot_profile_changes_only_the_serial_devices():
    # config/hardware.robot.yaml is merged over hardware.yaml: the boards' devices become the
    # robot PC's stable /dev/serial/by-id names, everything else is hardware.yaml's
    mock, robot = load_config(), load_config(profile="robot")
    for name, board in robot["boards"].items():
        assert board["device"].startswith("/dev/serial/by-id/"), name
        assert {k: v for k, v in board.items() if k != "device"} == {
            k: v for k, v in mock["boards"][name].items() if k != "device"
        }
    assert {k: v for k, v in robot.items() if k != "boards"} == {k: v for k, v in mock.items() if k != "boards"}
    with pytest.raises(ValueError, match=r"hardware profile 'lab' not found .*profiles: \['robot'\]"):
        load_config(profile="lab")
