"""Lifecycle driver nodes against the pty emulator: in-process, then as OS processes."""

import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import wait_for_service
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from mannequin.hardware.config import default_config_path, load_config, merge
from mannequin.hardware.supervisor import CANCELED, FAULT, REACHED, REJECTED
from mannequin.nodes.action_client import ActionClient
from mannequin.simulation.emulator import EmulatedRobot
from mannequin_interfaces.action import MoveActuators
from mannequin_interfaces.msg import JammingState
from mannequin_interfaces.srv import SetJamming

FAST = {
    "emulator": {
        "actuator": {"speed_m_s": 0.1, "accel_m_s2": 5.0},
        "stepper": {"speed_m_s": 0.2, "accel_m_s2": 5.0, "initial_position_m": 0.004},
        "pneumatic": {"bar_tau_s": 0.08, "vent_tau_s": 0.05, "pump_tau_s": 0.05},
    },
    "serial": {
        "timeout_s": 0.06,
        "retries": 3,
        "backoff_initial_s": 0.05,
        "backoff_max_s": 0.2,
        "firmware_watchdog_s": 0.5,
        "slow_reply_warn_s": 0.035,
        "health_window_s": 0.3,
    },
}


@pytest.fixture
def fast_config(tmp_path):
    data = merge(yaml.safe_load(default_config_path().read_text()), FAST)
    path = tmp_path / "hardware.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture
def robot(tmp_path, fast_config):
    devdir = tmp_path / "dev"
    r = EmulatedRobot(load_config(fast_config), link_dir=str(devdir)).start()
    r.devdir = str(devdir)
    yield r
    r.close()
    assert r.violations() == []


def node_params(fast_config, robot, **extra):
    p = [
        Parameter("config_file", value=str(fast_config)),
        Parameter("device_dir", value=robot.devdir),
        Parameter("diagnostics_rate_hz", value=10.0),
    ]
    return p + [Parameter(k, value=v) for k, v in extra.items()]


class Collector:
    def __init__(self):
        self.msgs = []

    def __call__(self, msg):
        self.msgs.append(msg)

    def last_status(self, suffix):
        for arr in reversed(self.msgs):
            for st in arr.status:
                if st.name.endswith(suffix):
                    return st
        return None


def wait(pred, timeout=5.0, what="condition"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def send_goal(graph, client, names, positions, tol=0.0, timeout=0.0, cancel_after=None):
    goal = MoveActuators.Goal(joint_names=names, positions=list(positions), tolerance_m=tol, timeout_s=timeout)
    gh = graph.wait_for(client.send_goal_async(goal))
    assert gh.accepted
    if cancel_after is not None:
        time.sleep(cancel_after)
        graph.wait_for(gh.cancel_goal_async())
    return graph.wait_for(gh.get_result_async(), 15.0).result


def test_actuator_driver_lifecycle_actions_faults(graph, robot, fast_config):
    from mannequin.nodes.actuator_driver import MotionDriverNode

    node = graph.add(
        MotionDriverNode(
            context=graph.context, parameter_overrides=node_params(fast_config, robot, command_timeout_s=0.0)
        )
    )
    helper = graph.node("act_test_helper")
    diag, states = Collector(), Collector()
    helper.create_subscription(DiagnosticArray, "/diagnostics", diag, 50)
    helper.create_subscription(JointState, "/actuators/joint_states", states, 50)
    client = ActionClient(helper, MoveActuators, "/actuators/move")

    # unconfigured: diagnostics already published, truthfully STALE (port closed)
    wait(lambda: diag.last_status("actuators_a") is not None, what="diagnostics while unconfigured")
    assert diag.last_status("actuators_a").level == DiagnosticStatus.STALE
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    wait(
        lambda: (
            diag.last_status("actuators_b").level == DiagnosticStatus.OK
            and any(kv.value == "inactive" for kv in diag.last_status("actuators_b").values)
        ),
        what="OK while inactive",
    )
    assert client.wait_for_server(timeout_sec=5.0)
    res = send_goal(graph, client, [], np.full(27, 0.01))
    assert res.outcome == REJECTED and "inactive" in res.message
    assert not states.msgs  # lifecycle publisher silent while inactive

    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    wait(lambda: len(states.msgs) > 5, what="joint states")
    js = states.msgs[-1]
    assert js.name == [f"patch_{i:02d}" for i in range(1, 28)] and len(js.position) == 27

    targets = np.linspace(0.001, 0.019, 27)
    res = send_goal(graph, client, [], targets, tol=0.0003)
    assert res.outcome == REACHED and res.success, res.message
    assert np.max(np.abs(np.array(res.final_positions) - targets)) <= 0.0003 + 1e-9
    assert res.max_error_m <= 0.0003

    # a subset by name; the others hold
    res = send_goal(graph, client, ["patch_03", "patch_20"], [0.0, 0.02], tol=0.0003)
    assert res.outcome == REACHED and res.joint_names == ["patch_03", "patch_20"]

    # beyond the stroke: refused with a message, nothing sent (checked by the fixture)
    res = send_goal(graph, client, ["patch_01"], [0.025])
    assert res.outcome == REJECTED and "outside" in res.message

    # cancel stops the motion
    for n in ("actuators_a", "actuators_b"):
        robot.devices[n].fw.speed = 0.005
    res = send_goal(graph, client, [], np.full(27, 0.0), cancel_after=0.3)
    assert res.outcome == CANCELED
    time.sleep(0.05)
    fw = robot.devices["actuators_a"].fw
    np.testing.assert_allclose(fw.target, fw.x)
    assert fw.x.max() > 0.005  # stopped mid-way (it was at 10.7 mm, 5 mm/s)

    # the stop service (what /estop calls) ends a running goal and stops the rods
    stop = wait_for_service(helper, Trigger, "/actuators/stop")
    fut = client.send_goal_async(MoveActuators.Goal(positions=[0.02] * 27))
    gh = graph.wait_for(fut)
    time.sleep(0.2)
    assert graph.wait_for(stop.call_async(Trigger.Request())).success
    res = graph.wait_for(gh.get_result_async()).result
    assert res.outcome == CANCELED and "stop service" in res.message
    np.testing.assert_allclose(fw.target, fw.x)

    # unplug mid-goal: FAULT, ERROR on /diagnostics, then recovery by itself after replug
    fut = client.send_goal_async(MoveActuators.Goal(positions=[0.0] * 27, timeout_s=5.0))
    gh = graph.wait_for(fut)
    time.sleep(0.1)
    robot.devices["actuators_b"].unplug()
    res = graph.wait_for(gh.get_result_async(), 10.0).result
    assert res.outcome == FAULT and "actuators_b" in res.message
    wait(lambda: diag.last_status("actuators_b").level == DiagnosticStatus.ERROR, what="ERROR diagnostics")
    assert "disconnected" in diag.last_status("actuators_b").message
    robot.devices["actuators_b"].replug()
    wait(lambda: diag.last_status("actuators_b").level == DiagnosticStatus.OK, timeout=5.0, what="recovery")
    for n in ("actuators_a", "actuators_b"):
        robot.devices[n].fw.speed = 0.1
    res = send_goal(graph, client, [], np.full(27, 0.005), tol=0.0003)
    assert res.outcome == REACHED, res.message

    # topic command (forward-command style), then deactivate stops and cleanup closes
    pub = helper.create_publisher(Float64MultiArray, "/actuators/commands", 10)

    def commanded():  # re-publish: the first message may go out before discovery matched us
        pub.publish(Float64MultiArray(data=[0.015] * 27))
        return all(abs(robot.devices[b].fw.x[i] - 0.015) < 1e-6 for b, i in (("actuators_a", 0), ("actuators_b", -1)))

    wait(commanded, what="topic command executed")
    # a command beyond the stroke is refused whole: the rods stay at 15 mm
    pub.publish(Float64MultiArray(data=[0.015] * 26 + [0.021]))
    time.sleep(0.2)
    assert robot.devices["actuators_b"].fw.target[-1] == pytest.approx(0.015)
    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert node.group is None
    wait(lambda: diag.last_status("actuators_a").level == DiagnosticStatus.STALE, what="STALE after cleanup")


def test_configure_fails_cleanly_without_device(graph, tmp_path, fast_config):
    from mannequin.nodes.actuator_driver import MotionDriverNode

    node = graph.add(
        MotionDriverNode(
            context=graph.context,
            parameter_overrides=[
                Parameter("config_file", value=str(fast_config)),
                Parameter("device_dir", value=str(tmp_path / "none")),
            ],
        )
    )
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert node.group is None and node.state_label == "unconfigured"


def test_bad_node_parameters_raise_clear_errors(rclpy_context, fast_config):
    from mannequin.nodes.actuator_driver import MotionDriverNode
    from mannequin.nodes.jamming_controller import JammingControllerNode

    with pytest.raises(ValueError, match=r"state_rate_hz refused \(allowed \[1, 1000\]\).*value: 0.0"):
        MotionDriverNode(
            context=rclpy_context,
            parameter_overrides=[
                Parameter("config_file", value=str(fast_config)),
                Parameter("state_rate_hz", value=0.0),
            ],
        )
    with pytest.raises(ValueError, match=r"tolerance_pa refused \(allowed \[1, 80000\]\).*value: -5.0"):
        JammingControllerNode(
            context=rclpy_context,
            parameter_overrides=[
                Parameter("config_file", value=str(fast_config)),
                Parameter("tolerance_pa", value=-5.0),
            ],
        )
    with pytest.raises(ValueError, match="config file not found"):
        MotionDriverNode(
            context=rclpy_context, parameter_overrides=[Parameter("config_file", value="/nonexistent.yaml")]
        )


@pytest.mark.parametrize("node_name", ["actuator_driver", "stepper_driver", "jamming_controller"])
def test_each_driver_takes_its_defaults_from_its_own_parameter_file(
    rclpy_context, fast_config, tmp_path, monkeypatch, node_name
):
    """Without a --params-file (``ros2 run``) a driver declares exactly its config/<node>.yaml
    values; a changed file changes the node (one source of defaults)."""
    import shutil

    from mannequin.config import config_dir, node_parameters
    from mannequin.nodes.actuator_driver import MotionDriverNode
    from mannequin.nodes.jamming_controller import JammingControllerNode
    from mannequin.nodes.stepper_driver import StepperDriverNode

    cls = {"actuator_driver": MotionDriverNode, "stepper_driver": StepperDriverNode}.get(
        node_name, JammingControllerNode
    )
    cfg = tmp_path / "config"
    shutil.copytree(config_dir(), cfg)
    path = cfg / f"{node_name}.yaml"
    data = yaml.safe_load(path.read_text())
    data[node_name]["ros__parameters"]["state_rate_hz"] = 77.0
    path.write_text(yaml.safe_dump(data))
    file_values = node_parameters(f"{node_name}.yaml", node_name)
    for env, expected_rate in ((str(config_dir()), file_values["state_rate_hz"]), (str(cfg), 77.0)):
        monkeypatch.setenv("MANNEQUIN_CONFIG_DIR", env)
        node = cls(context=rclpy_context, parameter_overrides=[Parameter("config_file", value=str(fast_config))])
        try:
            assert node.get_parameter("state_rate_hz").value == expected_rate
            for key, value in file_values.items():
                if key != "state_rate_hz":
                    assert node.get_parameter(key).value == value, key
        finally:
            node.destroy_node()


def test_run_time_parameter_changes_are_checked_and_start_up_ones_are_read_only(rclpy_context, fast_config):
    """``ros2 param set`` on a driver: an out-of-range value is refused naming it, a value read
    only at start is read-only, an accepted one is what the node reads next."""
    from mannequin.nodes.actuator_driver import MotionDriverNode
    from mannequin.nodes.jamming_controller import JammingControllerNode

    for cls, good, bad in (
        (MotionDriverNode, ("default_tolerance_m", 0.0005), ("state_rate_hz", 0.0)),
        (JammingControllerNode, ("tolerance_pa", 1500.0), ("leak_warn_s", -1.0)),
    ):
        node = cls(context=rclpy_context, parameter_overrides=[Parameter("config_file", value=str(fast_config))])
        try:
            (refused,) = node.set_parameters([Parameter(bad[0], value=bad[1])])
            assert not refused.successful and bad[0] in refused.reason
            (read_only,) = node.set_parameters([Parameter("device_dir", value="/tmp/elsewhere")])
            assert not read_only.successful and node.get_parameter("device_dir").value == ""
            (accepted,) = node.set_parameters([Parameter(good[0], value=good[1])])
            assert accepted.successful and node.get_parameter(good[0]).value == good[1]
        finally:
            node.destroy_node()


def test_stepper_driver_homes_and_moves(graph, robot, fast_config):
    from mannequin.nodes.stepper_driver import StepperDriverNode

    node = graph.add(StepperDriverNode(context=graph.context, parameter_overrides=node_params(fast_config, robot)))
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    fw = robot.devices["steppers"].fw
    assert not fw.homed.any()
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert fw.homed.all() and np.all(fw.true_x == 0.0)  # started 4 mm out, homed to the switch
    helper = graph.node("step_test_helper")
    client = ActionClient(helper, MoveActuators, "/platforms/move")
    assert client.wait_for_server(timeout_sec=5.0)
    res = send_goal(graph, client, ["platform_left", "platform_right"], [0.035, 0.069], tol=0.0002)
    assert res.outcome == REACHED, res.message
    res = send_goal(graph, client, [], [0.08, 0.0])
    assert res.outcome == REJECTED


def test_jamming_controller_set_wait_and_stop(graph, robot, fast_config):
    from mannequin.nodes.jamming_controller import JammingControllerNode

    node = graph.add(
        JammingControllerNode(
            context=graph.context, parameter_overrides=node_params(fast_config, robot, autostart=True)
        )
    )
    wait(lambda: node.state_label == "active", what="autostart")
    helper = graph.node("jam_test_helper")
    states = Collector()
    helper.create_subscription(JammingState, "/jamming/state", states, 50)
    cli = wait_for_service(helper, SetJamming, "/jamming/set")
    req = SetJamming.Request(bar_names=["patch_01_a", "patch_01_b"], pressure_pa=[-80000.0], wait=True, timeout_s=3.0)
    res = graph.wait_for(cli.call_async(req))
    assert res.success, res.message
    assert res.bar_names == ["patch_01_a", "patch_01_b"]
    assert all(0.0 < t < 3.0 for t in res.settle_time_s)
    wait(lambda: states.msgs and states.msgs[-1].jammed[0] and states.msgs[-1].jammed[1], what="jammed state")
    st = states.msgs[-1]
    assert len(st.bar_names) == 54 and not st.jammed[2]
    assert st.pressure_pa[0] == pytest.approx(-80000.0, abs=2000.0)
    assert 0.0 < st.supply_pressure_pa <= 800000.0
    # refused requests carry a reason and send nothing
    bad = graph.wait_for(cli.call_async(SetJamming.Request(bar_names=["patch_02_a"], pressure_pa=[-90000.0])))
    assert not bad.success and "outside" in bad.message
    bad = graph.wait_for(cli.call_async(SetJamming.Request(bar_names=["nope"], pressure_pa=[-1000.0])))
    assert not bad.success and "unknown" in bad.message
    bad = graph.wait_for(
        cli.call_async(SetJamming.Request(bar_names=["patch_02_a", "patch_02_b"], pressure_pa=[-1.0, -2.0, -3.0]))
    )
    assert not bad.success and "3 values" in bad.message
    # without wait: NaN settle times
    res = graph.wait_for(cli.call_async(SetJamming.Request(pressure_pa=[-40000.0])))
    assert res.success and len(res.bar_names) == 54 and all(math.isnan(t) for t in res.settle_time_s)
    stop = wait_for_service(helper, Trigger, "/jamming/stop")
    assert graph.wait_for(stop.call_async(Trigger.Request())).success
    fw = robot.devices["pneumatics"].fw
    assert fw.pump_sp == 0.0 and np.all(fw.setpoint == 0.0)


def test_full_graph_as_processes(launcher, tmp_path, fast_config):
    """mock_hardware + the three drivers as OS processes, autostarted; all joints reach targets."""
    import rclpy
    from rclpy.context import Context

    devdir = str(tmp_path / "dev")
    common = ["--ros-args", "-p", f"config_file:={fast_config}", "-p", f"device_dir:={devdir}"]
    mock = launcher.start("mock_hardware", *common)
    launcher.wait_until(lambda: (tmp_path / "dev" / "pneumatics").exists(), 20.0, "mock_hardware ptys", [mock])
    drivers = [
        launcher.start(n, *common, "-p", "autostart:=true")
        for n in ("actuator_driver", "stepper_driver", "jamming_controller")
    ]
    ctx = Context()
    rclpy.init(context=ctx)
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("graph_test_client", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)

    def done(fut, timeout):
        t0 = time.monotonic()
        while not fut.done():
            ex.spin_once(timeout_sec=0.05)
            for p in [mock, *drivers]:
                p.check_alive()
            if time.monotonic() - t0 > timeout:
                raise AssertionError("future timed out; logs:\n" + "\n".join(p.log() for p in [mock, *drivers]))
        return fut.result()

    try:
        act = ActionClient(node, MoveActuators, "/actuators/move")
        plat = ActionClient(node, MoveActuators, "/platforms/move")
        assert act.wait_for_server(timeout_sec=30.0) and plat.wait_for_server(timeout_sec=30.0)
        targets = np.linspace(0.0, 0.02, 27)[::-1]
        results = {}
        for name, cli, _names, pos, tol in (
            ("act", act, [], targets, 0.0003),
            ("plat", plat, [], [0.02, 0.05], 0.0002),
        ):
            # the driver may still be activating: REJECTED while inactive, so retry until accepted work
            t0 = time.monotonic()
            while True:
                gh = done(cli.send_goal_async(MoveActuators.Goal(positions=list(pos), tolerance_m=tol)), 10.0)
                res = done(gh.get_result_async(), 20.0).result
                if res.outcome != REJECTED or time.monotonic() - t0 > 20.0:
                    break
                time.sleep(0.2)
            results[name] = res
        assert results["act"].outcome == REACHED, results["act"].message
        assert np.max(np.abs(np.array(results["act"].final_positions) - targets)) <= 0.0003 + 1e-9
        assert results["plat"].outcome == REACHED, results["plat"].message
        jam = node.create_client(SetJamming, "/jamming/set")
        assert jam.wait_for_service(timeout_sec=20.0)
        t0 = time.monotonic()
        while True:
            res = done(jam.call_async(SetJamming.Request(pressure_pa=[-80000.0], wait=True, timeout_s=5.0)), 10.0)
            if res.success or "not active" not in res.message or time.monotonic() - t0 > 20.0:
                break
            time.sleep(0.2)
        assert res.success, res.message
        assert len(res.settle_time_s) == 54 and all(0.0 < t < 5.0 for t in res.settle_time_s)
        res = done(jam.call_async(SetJamming.Request(pressure_pa=[0.0], wait=True, timeout_s=5.0)), 10.0)
        assert res.success, res.message
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    for p in drivers + [mock]:
        assert p.stop() in (0, -2), p.log()


def test_mock_hardware_fault_parameters_and_clear_service(graph, tmp_path, fast_config):
    from mannequin.nodes.mock_hardware import MockHardwareNode

    devdir = tmp_path / "dev"
    node = graph.add(
        MockHardwareNode(
            context=graph.context,
            parameter_overrides=[
                Parameter("config_file", value=str(fast_config)),
                Parameter("device_dir", value=str(devdir)),
                Parameter("emulator_overrides", value="{emulator: {actuator: {speed_m_s: 0.05}}}"),
            ],
        )
    )
    r = node.robot
    assert r.devices["actuators_a"].fw.speed == 0.05  # override applied
    assert (devdir / "actuators_a").resolve() == Path(r.devices["actuators_a"].path)
    results = node.set_parameters(
        [
            Parameter("actuators_a.garble_prob", value=0.25),
            Parameter("steppers.delay_s", value=0.01),
            Parameter("actuators_b.stuck_channels", value=[1, 4]),
            Parameter("actuators_a.external_load_n", value=[0.0] * 15 + [12.5]),
            Parameter("pneumatics.leaking_bars", value=["patch_02_b"]),
            Parameter("pneumatics.unplugged", value=True),
        ]
    )
    assert all(res.successful for res in results), [res.reason for res in results]
    assert r.devices["actuators_a"].garble_prob == 0.25 and r.devices["steppers"].delay_s == 0.01
    assert r.devices["actuators_b"].fw.stuck.tolist() == [i in (1, 4) for i in range(11)]
    assert r.devices["actuators_a"].fw.ext_load_n[15] == 12.5
    bars = node.cfg["boards"]["pneumatics"]["bars"]
    assert r.devices["pneumatics"].fw.leak_tau[bars.index("patch_02_b")] == pytest.approx(0.3)
    assert not (devdir / "pneumatics").exists()
    # invalid values are refused with a reason, and change nothing
    bad = node.set_parameters([Parameter("actuators_a.drop_prob", value=1.5)])[0]
    assert not bad.successful and "[0, 1]" in bad.reason
    bad = node.set_parameters([Parameter("actuators_a.external_load_n", value=[1.0, 2.0])])[0]
    assert not bad.successful and "16 values" in bad.reason
    bad = node.set_parameters([Parameter("pneumatics.leaking_bars", value=["nope"])])[0]
    assert not bad.successful and "unknown bar" in bad.reason
    helper = graph.node("mock_test_helper")
    clear = wait_for_service(helper, Trigger, "/mock_hardware/clear_faults")
    assert graph.wait_for(clear.call_async(Trigger.Request())).success
    assert (devdir / "pneumatics").exists() and r.devices["actuators_a"].garble_prob == 0.0
    assert not r.devices["actuators_b"].fw.stuck.any()
    state = node.robot_state()
    assert len(state["actuators"]) == 27 and len(state["platforms"]) == 2 and len(state["bars"]) == 54


@pytest.mark.parametrize("kind", ["actuators", "jamming"])
def test_a_timer_callback_after_destroy_returns(graph, robot, fast_config, kind):
    # the executor may run a timer callback it dispatched just before destroy_node killed the
    # timers; it must return at once (it once blocked forever on a lock destroy_node kept,
    # and the process then never exited: SIGKILL in CI)
    import threading

    from mannequin.nodes.actuator_driver import MotionDriverNode
    from mannequin.nodes.jamming_controller import JammingControllerNode

    cls = MotionDriverNode if kind == "actuators" else JammingControllerNode
    node = graph.add(cls(context=graph.context, parameter_overrides=node_params(fast_config, robot, autostart=True)))
    wait(lambda: node.state_label == "active", what="autostart")
    graph.executor.remove_node(node)
    graph.nodes.remove(node)
    node.destroy_node()
    callbacks = [node._on_control, node._on_diag] if kind == "actuators" else [node._on_state, node._on_diag]
    threads = [threading.Thread(target=cb, daemon=True) for cb in callbacks]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=3.0)
    assert not any(t.is_alive() for t in threads)


def test_cleanup_waits_for_a_polling_timer_callback(graph, robot, fast_config):
    # a CI run: cleanup closed the boards' reader pool while the diagnostics timer polled
    # them; the poll then raised in the executor and took the whole node down. Here the
    # poll is held for 0.3 s just before it reads on the pool, while cleanup runs.
    import threading

    from mannequin.nodes.actuator_driver import MotionDriverNode

    node = graph.add(MotionDriverNode(context=graph.context, parameter_overrides=node_params(fast_config, robot)))
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    pool, errors = node.group._pool, []  # the two boards are read concurrently on this pool
    read_all = pool.map

    def slow_map(*args, **kwargs):  # the poll has found the pool, and is about to use it
        time.sleep(0.3)
        return read_all(*args, **kwargs)

    pool.map = slow_map

    def diag_tick():
        try:
            node._on_diag()
        except Exception as exc:  # noqa: BLE001 - what the executor would have died of
            errors.append(exc)

    t = threading.Thread(target=diag_tick, daemon=True)
    t.start()
    time.sleep(0.1)  # inside the poll
    assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    t.join(timeout=5.0)
    assert not t.is_alive() and errors == [] and node.group is None
