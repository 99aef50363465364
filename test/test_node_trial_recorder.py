"""trial_recorder node: in-process service behaviour, and as a real process that is killed."""

import json
import os
import signal
import time

import pytest
from conftest import wait_for_service
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from mannequin.config import config_path
from mannequin.nodes.trial_recorder import TrialRecorder
from mannequin.recording.bag import bag_custom_data, read_bag, recover_bag


def _call(graph, client):
    return graph.wait_for(client.call_async(Trigger.Request()), timeout_s=10)


def _wait(predicate, timeout_s=10.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise TimeoutError(f"timed out waiting for {what}")


@pytest.fixture()
def recorder(graph, tmp_path):
    return graph.add(
        TrialRecorder(
            context=graph.context,
            parameter_overrides=[
                Parameter("bag_root", value=str(tmp_path / "bags")),
                Parameter("flush_period_s", value=0.1),
            ],
        )
    )


def test_records_exactly_what_is_published_between_start_and_stop(graph, recorder):
    helper = graph.node("trial_driver")
    start = wait_for_service(helper, Trigger, "/recorder/start")
    stop = wait_for_service(helper, Trigger, "/recorder/stop")
    cmd = helper.create_publisher(Float64MultiArray, "/actuators/commands", 10)
    meta = helper.create_publisher(String, "/trial/metadata", 10)
    _wait(lambda: cmd.get_subscription_count() and meta.get_subscription_count(), what="matching")
    for _ in range(3):  # before start: not recorded
        cmd.publish(Float64MultiArray(data=[-1.0] * 27))
    time.sleep(0.2)

    res = _call(graph, start)
    assert res.success, res.message
    bag_path = res.message
    trial = {"target": "population/f_0042.ply", "plan": {"method": "bvls", "strokes_m": [0.01] * 27}}
    meta.publish(String(data=json.dumps(trial)))
    for i in range(25):
        cmd.publish(Float64MultiArray(data=[0.0008 * i] * 27))
    _wait(
        lambda: (
            recorder._bag is not None
            and recorder._bag.counts["/actuators/commands"] == 25
            and recorder._bag.counts["/trial/metadata"] == 1
        ),
        what="25 commands recorded",
    )
    res = _call(graph, stop)
    assert res.success and res.message == bag_path

    data = read_bag(bag_path)
    assert len(data["/actuators/commands"]) == 25
    assert [m.data[0] for _, m in data["/actuators/commands"]] == [0.0008 * i for i in range(25)]
    times = [t for t, _ in data["/actuators/commands"]]
    assert times == sorted(times)
    assert json.loads(data["/trial/metadata"][0][1].data) == trial
    custom = bag_custom_data(bag_path)
    assert json.loads(custom["trial"]) == trial
    rec = json.loads(custom["recorder"])
    # receive times of the messages lie inside the recorder's start/stop interval
    assert rec["start_time_ns"] <= times[0] <= times[-1] <= rec["stop_time_ns"]
    assert rec["topics"]["/jamming/state"] == "mannequin_interfaces/msg/JammingState"
    assert rec["software"]["package"] == "mannequin"


def test_bad_requests_get_success_false_and_the_node_keeps_serving(graph, recorder, tmp_path):
    helper = graph.node("operator")
    start = wait_for_service(helper, Trigger, "/recorder/start")
    stop = wait_for_service(helper, Trigger, "/recorder/stop")
    res = _call(graph, stop)
    assert not res.success and "not recording" in res.message
    first = _call(graph, start)
    assert first.success
    again = _call(graph, start)
    assert not again.success and "already recording" in again.message and first.message in again.message
    assert _call(graph, stop).success
    # A bag root below a regular file cannot be created (root may write anywhere else).
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    recorder.set_parameters([Parameter("bag_root", value=str(blocker / "bags"))])
    res = _call(graph, start)
    assert not res.success and "cannot start recording" in res.message
    assert not _call(graph, stop).success
    recorder.set_parameters([Parameter("bag_root", value=str(tmp_path / "ok"))])
    res = _call(graph, start)
    assert res.success and res.message.startswith(str(tmp_path / "ok"))
    assert _call(graph, stop).success


def test_best_effort_publishers_need_best_effort_subscriptions(graph, tmp_path):
    """A sensor-data (best-effort) publisher is recorded on a best_effort topic and is
    reported, not silently lost, on a reliable one."""
    topics = ["/scanner/cloud", "/scan/error_cloud"]
    rec = graph.add(
        TrialRecorder(
            context=graph.context,
            parameter_overrides=[
                Parameter("bag_root", value=str(tmp_path)),
                Parameter("topics", value=topics),
                Parameter("types", value=["sensor_msgs/msg/PointCloud2"] * 2),
                Parameter("reliability", value=["best_effort", "reliable"]),
            ],
        )
    )
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2

    helper = graph.node("scanner_like")
    pubs = [helper.create_publisher(PointCloud2, t, qos_profile_sensor_data) for t in topics]
    _wait(lambda: pubs[0].get_subscription_count() == 1, what="best-effort match")
    _wait(lambda: rec.incompatible_qos.get("/scan/error_cloud", 0) >= 1, what="incompatible QoS event")
    assert pubs[1].get_subscription_count() == 0 and "/scanner/cloud" not in rec.incompatible_qos
    ok, path = rec.start_recording()
    assert ok
    for p in pubs:
        p.publish(PointCloud2(width=7))
    _wait(lambda: rec._bag.counts["/scanner/cloud"] == 1, what="cloud recorded")
    assert rec.stop_recording() == (True, path)
    data = read_bag(path)
    assert [m.width for _, m in data["/scanner/cloud"]] == [7] and data["/scan/error_cloud"] == []


@pytest.mark.parametrize(
    "overrides, match",
    [
        ([Parameter("types", value=["std_msgs/msg/String"])], "same length"),
        (
            [
                Parameter("topics", value=["/a"]),
                Parameter("types", value=["std_msgs/msg/String"]),
                Parameter("reliability", value=["sometimes"]),
            ],
            "reliable | best_effort",
        ),
        (
            [
                Parameter("topics", value=["/a"]),
                Parameter("types", value=["nopkg/msg/X"]),
                Parameter("reliability", value=["reliable"]),
            ],
            "nopkg/msg/X",
        ),
        (
            [
                Parameter("topics", value=["/a", "/a"]),
                Parameter("types", value=["std_msgs/msg/String"] * 2),
                Parameter("reliability", value=["reliable"] * 2),
            ],
            "twice",
        ),
        ([Parameter("compression", value="lz4")], "compression"),
        ([Parameter("bag_prefix", value="a/b")], "bag_prefix"),
        ([Parameter("flush_period_s", value=0.0)], "flush_period_s"),
    ],
)
def test_bad_configuration_is_refused_at_start_up(rclpy_context, overrides, match):
    with pytest.raises(ValueError, match=match):
        TrialRecorder(context=rclpy_context, parameter_overrides=overrides)


def test_runtime_parameter_changes_are_checked(recorder):
    assert recorder._flush_timer.timer_period_ns == 100_000_000
    assert recorder.set_parameters([Parameter("flush_period_s", value=0.5)])[0].successful
    assert recorder._flush_timer.timer_period_ns == 500_000_000  # the checkpoint timer follows
    for bad in (
        Parameter("flush_period_s", value=120.0),
        Parameter("compression", value="gzip"),
        Parameter("bag_prefix", value="x/y"),
        Parameter("topics", value=["/only"]),
    ):
        res = recorder.set_parameters([bad])[0]
        assert not res.successful and res.reason, bad.name
    assert recorder.get_parameter("compression").value == "none"


def _recorder_process(launcher, bag_root, *extra):
    return launcher.start(
        "trial_recorder",
        "--ros-args",
        "--params-file",
        str(config_path("trial_recorder.yaml")),
        "-p",
        f"bag_root:={bag_root}",
        "-p",
        "flush_period_s:=0.2",
        *extra,
    )


def _count(path, topic):
    try:
        return len(read_bag(path)[topic])
    except Exception:  # noqa: BLE001 - not there yet
        return -1


def test_bag_survives_sigkill_of_the_recorder_process(launcher, graph, tmp_path):
    proc = _recorder_process(launcher, tmp_path)
    helper = graph.node("trial_publisher")
    start = wait_for_service(helper, Trigger, "/recorder/start")
    pub = helper.create_publisher(JointState, "/actuators/joint_states", 50)
    launcher.wait_until(lambda: pub.get_subscription_count() > 0, what="subscription", procs=[proc])
    res = _call(graph, start)
    assert res.success, res.message
    names = [f"patch_{k:02d}" for k in range(1, 28)]
    for i in range(40):
        pub.publish(JointState(name=names, position=[1e-4 * i] * 27))
    # Every message is on disk once a checkpoint after the last one has happened.
    launcher.wait_until(
        lambda: _count(res.message, "/actuators/joint_states") == 40, what="40 messages checkpointed", procs=[proc]
    )
    os.killpg(proc.proc.pid, signal.SIGKILL)
    proc.proc.wait(timeout=5)
    assert proc.proc.returncode == -signal.SIGKILL
    data = read_bag(res.message)["/actuators/joint_states"]
    assert [m.position[5] for _, m in data] == [1e-4 * i for i in range(40)]
    assert list(data[0][1].name) == names
    # Killed: no stop time was ever written, the start metadata is there.
    rec = json.loads(bag_custom_data(res.message)["recorder"])
    assert rec["stop_time_ns"] is None and rec["start_time_ns"] > 0
    # recover completes it: stop time = the last message's receive stamp, and says why
    fixed = recover_bag(res.message)
    done = json.loads(bag_custom_data(fixed)["recorder"])
    last = read_bag(fixed)["/actuators/joint_states"][-1][0]
    assert done["stop_time_ns"] == last and done["start_time_ns"] == rec["start_time_ns"] <= last
    assert "recovered" in done["stop_reason"] and done["stop_time_utc"]
    assert len(read_bag(fixed)["/actuators/joint_states"]) == 40


def test_sigint_closes_the_open_bag_cleanly(launcher, graph, tmp_path):
    proc = _recorder_process(launcher, tmp_path)
    helper = graph.node("trial_publisher2")
    start = wait_for_service(helper, Trigger, "/recorder/start")
    pub = helper.create_publisher(String, "/trial/result", 10)
    launcher.wait_until(lambda: pub.get_subscription_count() > 0, what="subscription", procs=[proc])
    res = _call(graph, start)
    pub.publish(String(data='{"success": true}'))
    launcher.wait_until(lambda: _count(res.message, "/trial/result") == 1, what="result recorded", procs=[proc])
    assert proc.stop() == 0
    rec = json.loads(bag_custom_data(res.message)["recorder"])
    assert rec["stop_time_ns"] >= rec["start_time_ns"]
    assert "stopped" in proc.log_path.read_text()  # log() flushes the file stop() closed


def test_sigkill_at_an_arbitrary_moment_leaves_a_readable_prefix(launcher, graph, tmp_path):
    """Killed while messages stream in and checkpoints run every 20 ms: the bag reads back
    (recovery only for a kill inside the checkpoint's single write) and holds a gap-free
    prefix of what was sent, at least what a reader had seen before the kill."""
    # Queues deep enough for the whole stream: the test is about the file, not about how much
    # stall a KEEP_LAST queue absorbs on a loaded machine (a queue overflow drops the oldest).
    proc = _recorder_process(launcher, tmp_path, "-p", "flush_period_s:=0.02", "-p", "qos_depth:=1000")
    helper = graph.node("stream_publisher")
    start = wait_for_service(helper, Trigger, "/recorder/start")
    pub = helper.create_publisher(Float64MultiArray, "/actuators/commands", 1000)
    launcher.wait_until(lambda: pub.get_subscription_count() > 0, what="subscription", procs=[proc])
    path = _call(graph, start).message
    seen_before_kill = 0
    for i in range(300):
        pub.publish(Float64MultiArray(data=[float(i)] * 27))
        time.sleep(0.002)
        if i == 150:
            seen_before_kill = _count(path, "/actuators/commands")
    os.killpg(proc.proc.pid, signal.SIGKILL)
    proc.proc.wait(timeout=5)
    try:
        data = read_bag(path)
    except Exception:  # noqa: BLE001 - the kill hit the checkpoint write itself
        from mannequin.recording.bag import recover_bag

        data = read_bag(recover_bag(path))
    got = [m.data[0] for _, m in data["/actuators/commands"]]
    assert got == [float(i) for i in range(len(got))]
    assert len(got) >= max(seen_before_kill, 1)
