"""The ros2 launch file against config/graph.yaml, and mannequin_launch as real processes."""

import os
import re
import shutil
import signal
import stat
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from conftest import REPO, wait_for_service
from std_srvs.srv import Trigger

from mannequin.launching import NodeSpec, load_graph, node_command, parse_graph, select_nodes

LAUNCH_FILE = REPO / "launch_scripts" / "mannequin.launch.py"
CONFIG = REPO / "config"


class _Recorded:
    """Stand-in for a launch / launch_ros action class: records its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _run_launch_file(monkeypatch, **arguments):
    """The launch file's description and the node actions of its OpaqueFunction, run against
    recording stand-ins of ``launch`` and ``launch_ros`` (not installable here: ROS's own
    ``ros2 launch`` runs the same file on the robot PC); launch arguments from ``arguments``."""
    import types

    classes = {}

    def module(name, **attrs):
        m = types.ModuleType(name)
        for k, v in attrs.items():
            setattr(m, k, v)
        monkeypatch.setitem(sys.modules, name, m)
        return m

    def recorder(name):
        classes[name] = type(name, (_Recorded,), {})
        return classes[name]

    class LaunchConfiguration(_Recorded):
        def perform(self, context):
            return context[self.args[0]]

    module("launch", LaunchDescription=recorder("LaunchDescription"))
    module(
        "launch.actions",
        **{n: recorder(n) for n in ("DeclareLaunchArgument", "LogInfo", "OpaqueFunction", "SetEnvironmentVariable")},
    )
    module("launch.conditions", IfCondition=recorder("IfCondition"))
    module("launch.substitutions", LaunchConfiguration=LaunchConfiguration)
    module("launch_ros")
    module("launch_ros.actions", Node=recorder("Node"), LifecycleNode=recorder("LifecycleNode"))
    module("ament_index_python")
    module("ament_index_python.packages", get_package_share_directory=lambda pkg: f"/share/{pkg}")
    namespace: dict = {"__name__": "mannequin_launch_file"}
    exec(compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), "exec"), namespace)
    description = namespace["generate_launch_description"]()
    entities = description.args[0]
    declared = {e.args[0]: e.kwargs["default_value"] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    (opaque,) = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    context = {**declared, "config": str(CONFIG), **arguments}
    nodes = [a for a in opaque.kwargs["function"](context) if type(a).__name__ in ("Node", "LifecycleNode")]
    return declared, nodes


@pytest.mark.parametrize("hardware", ["", "robot"])
def test_launch_file_starts_exactly_the_graph_of_graph_yaml(monkeypatch, hardware):
    declared, nodes = _run_launch_file(monkeypatch, hardware=hardware)
    assert list(declared) == ["hardware", "mock", "config"] and declared["hardware"] == ""
    specs, _ = load_graph()
    assert [n.kwargs["name"] for n in nodes] == [s.name for s in specs]
    for n, s in zip(nodes, specs):
        kw = n.kwargs
        assert kw["package"] == "mannequin" and kw["executable"] == s.executable, s.name
        assert (type(n).__name__ == "LifecycleNode") == s.ready_lifecycle, s.name
        assert ("condition" in kw) == s.mock_only, s.name  # only mock_hardware depends on mock:=
        if s.mock_only:
            assert kw["condition"].args[0].args == ("mock",)
        files = [str(CONFIG / f) for f in s.params if (CONFIG / f).is_file()]
        overrides = dict(s.parameters)
        if hardware and s.ready_lifecycle:
            overrides["hardware_profile"] = hardware
        assert kw["parameters"] == files + ([overrides] if overrides else []), s.name
        assert kw.get("respawn", False) == s.respawn, s.name
        if s.respawn:
            assert (kw["respawn_max_retries"], kw["respawn_delay"]) == (s.respawn_max, s.respawn_delay_s), s.name
    # the launch file names no node itself: the list is graph.yaml's alone
    text = LAUNCH_FILE.read_text()
    assert not [s.name for s in specs if f'"{s.name}"' in text]


def test_graph_names_every_console_script_node_and_its_parameter_file():
    """Every node executable that setup.py registers is in the graph, and each node's
    parameter file exists and carries a section for that node name."""
    setup = (REPO / "setup.py").read_text()
    registered = re.findall(r'^\s+"(\w+)",$', setup.split("NODES = [")[1].split("]")[0], re.M)
    specs, _ = load_graph()
    assert sorted(s.executable for s in specs) == sorted(registered)
    for s in specs:
        assert s.params, s.name
        for f in s.params:
            assert s.name in yaml.safe_load((CONFIG / f).read_text()), f


@pytest.mark.parametrize(
    "graph, match",
    [
        ({}, "non-empty list"),
        ({"nodes": [{"name": "a"}]}, "needs 'name' and 'executable'"),
        ({"nodes": [{"name": "a", "executable": "a"}]}, "declares no readiness"),
        ({"nodes": [{"name": "a", "executable": "a", "ready": {"lifecycle": "inactive"}}]}, "must be 'active'"),
        ({"nodes": [{"name": "a", "executable": "a", "colour": 1, "ready": {"services": ["/x"]}}]}, "unknown keys"),
        (
            {"nodes": [{"name": "a", "executable": "a", "params": "a.yaml", "ready": {"services": ["/x"]}}]},
            "list of files",
        ),
        ({"nodes": [{"name": "a", "executable": "a", "ready": {"services": ["/x"]}}] * 2}, "unique"),
        (
            {"nodes": [{"name": "a", "executable": "a", "ready": {"services": ["/x"]}}], "ready_timeout_s": 0},
            "ready_timeout_s",
        ),
    ],
)
def test_bad_graph_files_are_refused(graph, match):
    with pytest.raises(ValueError, match=match):
        parse_graph(graph)


def test_node_selection_and_command_lines(tmp_path):
    specs, _ = load_graph()
    names = [s.name for s in select_nodes(specs, mock=False)]
    assert "mock_hardware" not in names and len(names) == len(specs) - 1
    assert [s.name for s in select_nodes(specs, mock=True)] == [s.name for s in specs]
    assert [s.name for s in select_nodes(specs, mock=False, only=["trial_recorder", "shape_commander"])] == [
        "shape_commander",
        "trial_recorder",
    ]  # graph order, not command-line order
    with pytest.raises(ValueError, match="unknown node"):
        select_nodes(specs, mock=False, only=["trial_recorder", "nosuch"])
    with pytest.raises(ValueError, match="only with --mock"):
        select_nodes(specs, mock=False, only=["mock_hardware"])

    (tmp_path / "present.yaml").write_text("x: {ros__parameters: {}}\n")
    spec = NodeSpec(
        name="renamed",
        executable="trial_recorder",
        params=("present.yaml", "absent.yaml"),
        parameters={"autostart": True, "rate_hz": 50.0, "names": ["a", "b"]},
        ready_services=("/x",),
    )
    warnings = []
    argv = node_command(spec, tmp_path, warnings.append)
    assert argv[1:] == [
        "--ros-args",
        "-r",
        "__node:=renamed",
        "--params-file",
        str(tmp_path / "present.yaml"),
        "-p",
        "autostart:=true",
        "-p",
        "rate_hz:=50.0",
        "-p",
        "names:=[a,b]",
    ]
    assert Path(argv[0]).name == "trial_recorder" and os.access(argv[0], os.X_OK)
    assert len(warnings) == 1 and "absent.yaml" in warnings[0]
    with pytest.raises(FileNotFoundError, match="no_such_exe"):
        node_command(NodeSpec(name="n", executable="no_such_exe", ready_services=("/x",)), tmp_path)


# -- real processes ---------------------------------------------------------------------------
def _wait_log(proc, text, launcher, timeout_s=30.0):
    launcher.wait_until(
        lambda: text in proc.log_path.read_text(errors="replace"), timeout_s=timeout_s, what=repr(text), procs=[proc]
    )


def _child_pid(proc, name):
    m = re.search(rf"started {name} \(pid (\d+)\)", proc.log_path.read_text())
    return int(m.group(1))


def _gone(pid, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def test_launcher_starts_a_subset_serves_it_and_stops_on_sigint(launcher, graph, tmp_path):
    proc = launcher.start("mannequin_launch", "--only", "trial_recorder")
    _wait_log(proc, "graph ready: trial_recorder", launcher)
    child = _child_pid(proc, "trial_recorder")
    helper = graph.node("launch_test_client")
    start = wait_for_service(helper, Trigger, "/recorder/start")
    stop = wait_for_service(helper, Trigger, "/recorder/stop")
    # the recorder of this graph answers (bags under the config's bag_root: use a stop only)
    res = graph.wait_for(stop.call_async(Trigger.Request()))
    assert not res.success and "not recording" in res.message
    assert start.service_is_ready()
    os.killpg(proc.proc.pid, signal.SIGINT)
    assert proc.proc.wait(timeout=20) == 0
    assert _gone(child)
    log = proc.log_path.read_text()
    from mannequin.config import node_parameters

    n_topics = len(node_parameters("trial_recorder.yaml", "trial_recorder")["topics"])
    assert re.search(rf"^\[trial_recorder\] .*ready: {n_topics} topics", log, re.M)  # prefixed node output
    assert "[mannequin_launch] all nodes stopped" in log


def _graph_copy(tmp_path, **changes):
    """A config copy whose graph.yaml nodes get ``changes[name]`` merged in."""
    cfg = _config_copy(tmp_path)
    graph = yaml.safe_load((cfg / "graph.yaml").read_text())
    for node in graph["nodes"]:
        node.update(changes.get(node["name"], {}))
    (cfg / "graph.yaml").write_text(yaml.safe_dump(graph))
    return cfg


def test_a_dead_node_is_respawned_up_to_its_limit_then_the_launcher_exits_nonzero(launcher, graph, tmp_path):
    cfg = _graph_copy(tmp_path, trial_recorder={"respawn": True, "respawn_max": 1, "respawn_delay_s": 0.2})
    proc = launcher.start("mannequin_launch", "--only", "trial_recorder", "--grace", "3", "--config-dir", str(cfg))
    _wait_log(proc, "graph ready", launcher)
    first = _child_pid(proc, "trial_recorder")
    os.kill(first, signal.SIGKILL)
    _wait_log(proc, "respawned trial_recorder", launcher)
    assert "trial_recorder exited unexpectedly with code -9; respawning in 0.2 s (1/1)" in proc.log_path.read_text()
    helper = graph.node("respawn_test_client")
    stop = wait_for_service(helper, Trigger, "/recorder/stop")
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # the old process's discovery entry may answer nothing
        fut = stop.call_async(Trigger.Request())
        t0 = time.monotonic()
        while not fut.done() and time.monotonic() - t0 < 2:
            time.sleep(0.02)
        if fut.done():
            break
    assert fut.done() and "not recording" in fut.result().message  # the new recorder answers
    second = [int(m) for m in re.findall(r"respawned trial_recorder \(pid (\d+)\)", proc.log_path.read_text())]
    assert second and second[0] != first
    os.kill(second[0], signal.SIGKILL)
    assert proc.proc.wait(timeout=20) == 1  # limit reached, no node left
    log = proc.log_path.read_text()
    assert "trial_recorder exited unexpectedly with code -9 (respawn limit 1 reached)" in log
    assert "no node left running" in log


def test_without_its_diagnostics_node_the_launcher_says_so_and_still_respawns(launcher, graph, tmp_path):
    """The fallback when the launcher's own ROS node cannot start: no per-process statuses,
    the reason printed, and supervision (respawn, clean SIGINT) unchanged."""
    cfg = _graph_copy(tmp_path, trial_recorder={"respawn": True, "respawn_max": 1, "respawn_delay_s": 0.2})
    script = str(REPO / "test" / "support" / "launcher_without_monitor.py")
    proc = launcher.start(script, "--only", "trial_recorder", "--grace", "3", "--config-dir", str(cfg))
    _wait_log(proc, "graph ready", launcher)
    _wait_log(proc, "no /diagnostics of the node processes: rcl node creation failed (test)", launcher)
    first = _child_pid(proc, "trial_recorder")
    os.kill(first, signal.SIGKILL)
    _wait_log(proc, "respawned trial_recorder", launcher)
    second = int(re.search(r"respawned trial_recorder \(pid (\d+)\)", proc.log_path.read_text()).group(1))
    assert second != first and not _gone(second, timeout_s=0.5)
    os.killpg(proc.proc.pid, signal.SIGINT)
    assert proc.proc.wait(timeout=20) == 0  # respawned: no node lost
    assert _gone(second)
    assert "[mannequin_launch] all nodes stopped" in proc.log_path.read_text()


def test_one_dead_node_does_not_stop_the_rest_of_the_graph(launcher, graph, tmp_path):
    cfg = _graph_copy(tmp_path, trial_recorder={"respawn": False}, scan_evaluator={"respawn": False})
    proc = launcher.start(
        "mannequin_launch", "--only", "scan_evaluator,trial_recorder", "--grace", "3", "--config-dir", str(cfg)
    )
    _wait_log(proc, "graph ready", launcher)
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    statuses = {}  # node -> (level, message) of the launcher's latest process status
    graph.node("process_status_listener").create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: statuses.update(
            {s.hardware_id: (s.level, s.message) for s in m.status if s.name.startswith("mannequin_launch: ")}
        ),
        10,
    )
    deadline = time.monotonic() + 20
    while len(statuses) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert {n: lv for n, (lv, _) in statuses.items()} == {
        "scan_evaluator": DiagnosticStatus.OK,
        "trial_recorder": DiagnosticStatus.OK,
    }, statuses
    os.kill(_child_pid(proc, "trial_recorder"), signal.SIGKILL)
    _wait_log(
        proc,
        "trial_recorder exited unexpectedly with code -9 (respawn off); the rest of the graph keeps running",
        launcher,
    )
    deadline = time.monotonic() + 10
    while statuses["trial_recorder"][0] != DiagnosticStatus.ERROR and time.monotonic() < deadline:
        time.sleep(0.05)
    assert statuses["trial_recorder"] == (DiagnosticStatus.ERROR, "exited with code -9 (respawn off); not running")
    assert statuses["scan_evaluator"][0] == DiagnosticStatus.OK and "running (pid" in statuses["scan_evaluator"][1]
    time.sleep(0.5)
    assert proc.alive()
    evaluator = _child_pid(proc, "scan_evaluator")
    os.kill(evaluator, 0)  # still running
    from mannequin_interfaces.srv import EvaluateScan

    client = wait_for_service(graph.node("still_serving"), EvaluateScan, "/scan/evaluate")
    res = graph.wait_for(client.call_async(EvaluateScan.Request()), timeout_s=30)
    assert not res.success and "scan" in res.message  # answered: the evaluator still serves
    os.killpg(proc.proc.pid, signal.SIGINT)
    assert proc.proc.wait(timeout=30) == 1  # a node was lost during the run


def _config_copy(tmp_path):
    cfg = tmp_path / "config"
    shutil.copytree(CONFIG, cfg)
    return cfg


def test_launcher_reports_a_node_that_fails_before_it_is_ready(launcher, tmp_path):
    cfg = _config_copy(tmp_path)
    rec = cfg / "trial_recorder.yaml"
    rec.write_text(rec.read_text().replace("compression: none", "compression: lz4"))
    proc = launcher.start("mannequin_launch", "--only", "trial_recorder", "--config-dir", str(cfg))
    assert proc.proc.wait(timeout=30) == 1
    log = proc.log_path.read_text()
    assert "compression" in log and "trial_recorder exited with code 1 before it was ready" in log


def test_a_node_ignoring_sigint_is_killed_after_the_grace_period(launcher, tmp_path):
    """A hung node does not hang the shutdown: SIGINT, then SIGKILL after --grace."""
    stubborn = tmp_path / "stubborn_node"
    stubborn.write_text(
        textwrap.dedent(f"""\
        #!{sys.executable}
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("ignoring SIGINT", flush=True)
        while True:
            time.sleep(1)
        """)
    )
    stubborn.chmod(stubborn.stat().st_mode | stat.S_IEXEC)
    cfg = _config_copy(tmp_path)
    graph = yaml.safe_load((cfg / "graph.yaml").read_text())
    graph["nodes"].append({"name": "stubborn", "executable": str(stubborn), "ready": {"services": ["/recorder/start"]}})
    (cfg / "graph.yaml").write_text(yaml.safe_dump(graph))
    proc = launcher.start(
        "mannequin_launch", "--only", "trial_recorder,stubborn", "--grace", "1", "--config-dir", str(cfg)
    )
    _wait_log(proc, "graph ready: trial_recorder, stubborn", launcher)
    pid = _child_pid(proc, "stubborn")
    os.killpg(proc.proc.pid, signal.SIGTERM)
    assert proc.proc.wait(timeout=20) == 0
    assert _gone(pid)
    log = proc.log_path.read_text()
    assert "[stubborn] ignoring SIGINT" in log
    assert "received SIGTERM" in log and "stubborn still running after 1.0 s: SIGKILL" in log


@pytest.mark.parametrize(
    "args, match",
    [
        (["--only", "nosuch"], "unknown node"),
        (["--only", "mock_hardware"], "only with --mock"),
        (["--grace", "-1"], "--grace"),
        (["--ready-timeout", "0"], "--ready-timeout"),
    ],
)
def test_bad_command_lines_exit_2_with_a_message(launcher, args, match):
    proc = launcher.start("mannequin_launch", *args)
    assert proc.proc.wait(timeout=20) == 2
    assert match in proc.log_path.read_text()


def test_mock_hardware_is_up_before_the_rest_starts(launcher):
    """--mock starts the emulated boards first, so the drivers' first configure finds them."""
    proc = launcher.start("mannequin_launch", "--mock", "--only", "mock_hardware,trial_recorder")
    _wait_log(proc, "graph ready: mock_hardware, trial_recorder", launcher)
    log = proc.log_path.read_text()
    assert log.index("[mannequin_launch] mock_hardware ready") < log.index("started trial_recorder")
    os.killpg(proc.proc.pid, signal.SIGINT)
    assert proc.proc.wait(timeout=20) == 0


def test_a_killed_launcher_leaves_no_orphan_nodes(launcher):
    proc = launcher.start("mannequin_launch", "--only", "trial_recorder")
    _wait_log(proc, "graph ready", launcher)
    child = _child_pid(proc, "trial_recorder")
    os.killpg(proc.proc.pid, signal.SIGKILL)  # the launcher's group only: nodes have their own
    proc.proc.wait(timeout=5)
    assert _gone(child, timeout_s=10.0)


def test_the_hardware_profile_goes_to_the_drivers_only(capsys):
    from mannequin.launching import main

    assert main(["--hardware", "robot", "--list"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if not line.startswith("#")]
    with_profile = {line.split()[0].rsplit("/", 1)[-1] for line in lines if "hardware_profile:=robot" in line}
    assert with_profile == {"actuator_driver", "stepper_driver", "jamming_controller"}
    assert main(["--hardware", "lab", "--list"]) == 2
    assert "hardware profile 'lab' not found" in capsys.readouterr().err
    assert main(["--hardware", "robot", "--mock", "--list"]) == 2
    assert "does not go with --mock" in capsys.readouterr().err
