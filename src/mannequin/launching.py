"""``mannequin_launch``: start the node graph of ``config/graph.yaml`` where ``ros2 launch``
is absent (it stands in for ``ros2 launch mannequin mannequin.launch.py``; both read the
same config).

Each node executable runs as its own process (own session, so a terminal's Ctrl-C reaches
the launcher only and the launcher decides the order) with
``--ros-args -r __node:=<name> --params-file <config>/<file> -p <key>:=<value>``; its output
is prefixed with ``[<name>]``. The launcher waits until every node is ready (its services
advertised, lifecycle nodes active), then supervises: a node that exits is restarted when
its ``respawn`` policy allows (``respawn: true``, at most ``respawn_max`` times, after
``respawn_delay_s``, as launch_ros's ``respawn`` / ``respawn_max_retries``), else it is
reported and the rest of the graph keeps running; the launcher ends by itself only when no
node is left. While it supervises, the launcher publishes one ``/diagnostics`` status per node
process (:class:`ProcessMonitor`): a killed node is named at once, where its DDS entries
outlive it by the participant's lease (~20 s). SIGINT / SIGTERM shut down cleanly: SIGINT to
every node (reverse start order), SIGKILL to those still alive after ``--grace`` seconds.

Exit codes: 0 clean shutdown with no node lost, 1 a node died (and was not respawned) or the
graph was not ready in time, 2 bad command line or graph file.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mannequin.config import config_dir, load_yaml

GRAPH_FILE = "graph.yaml"
_NODE_KEYS = {
    "name",
    "executable",
    "params",
    "parameters",
    "mock_only",
    "ready",
    "respawn",
    "respawn_max",
    "respawn_delay_s",
}


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph, as declared in ``config/graph.yaml``."""

    name: str
    executable: str
    params: tuple[str, ...] = ()
    parameters: dict[str, Any] = field(default_factory=dict)
    mock_only: bool = False
    ready_services: tuple[str, ...] = ()
    ready_lifecycle: bool = False
    respawn: bool = False
    respawn_max: int = 3
    respawn_delay_s: float = 1.0


def parse_graph(data: dict[str, Any]) -> tuple[list[NodeSpec], float]:
    """Validate a graph mapping (the content of graph.yaml); returns (nodes, ready timeout [s])."""
    nodes = data.get("nodes")
    if not isinstance(nodes, list) or not nodes:
        raise ValueError("graph: 'nodes' must be a non-empty list")
    specs: list[NodeSpec] = []
    for i, entry in enumerate(nodes):
        if not isinstance(entry, dict) or "name" not in entry or "executable" not in entry:
            raise ValueError(f"graph: node #{i} needs 'name' and 'executable'")
        unknown = set(entry) - _NODE_KEYS
        if unknown:
            raise ValueError(f"graph: node {entry['name']!r} has unknown keys {sorted(unknown)}")
        ready = entry.get("ready") or {}
        lifecycle = ready.get("lifecycle")
        if lifecycle not in (None, "active"):
            raise ValueError(f"graph: node {entry['name']!r}: ready.lifecycle must be 'active'")
        services = tuple(ready.get("services") or ())
        if not services and lifecycle is None:
            raise ValueError(f"graph: node {entry['name']!r} declares no readiness (ready.services or ready.lifecycle)")
        params = entry.get("params") or []
        if isinstance(params, str):
            raise ValueError(f"graph: node {entry['name']!r}: 'params' must be a list of files")
        respawn_max, respawn_delay = entry.get("respawn_max", 3), entry.get("respawn_delay_s", 1.0)
        if not isinstance(respawn_max, int) or isinstance(respawn_max, bool) or respawn_max < 0:
            raise ValueError(f"graph: node {entry['name']!r}: respawn_max must be an integer >= 0")
        if not isinstance(respawn_delay, (int, float)) or not respawn_delay >= 0:
            raise ValueError(f"graph: node {entry['name']!r}: respawn_delay_s must be >= 0")
        specs.append(
            NodeSpec(
                name=str(entry["name"]),
                executable=str(entry["executable"]),
                params=tuple(str(p) for p in params),
                parameters=dict(entry.get("parameters") or {}),
                mock_only=bool(entry.get("mock_only", False)),
                ready_services=services,
                ready_lifecycle=lifecycle == "active",
                respawn=bool(entry.get("respawn", False)),
                respawn_max=int(respawn_max),
                respawn_delay_s=float(respawn_delay),
            )
        )
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"graph: node names must be unique, got {names}")
    timeout = float(data.get("ready_timeout_s", 60.0))
    if not timeout > 0:
        raise ValueError(f"graph: ready_timeout_s must be > 0, got {timeout}")
    return specs, timeout


def load_graph(name: str = GRAPH_FILE) -> tuple[list[NodeSpec], float]:
    """``config/graph.yaml`` (or ``name``) parsed and validated."""
    return parse_graph(load_yaml(name))


def select_nodes(specs: Sequence[NodeSpec], *, mock: bool, only: Sequence[str] | None = None) -> list[NodeSpec]:
    """The nodes to start: all (mock_only ones only with ``mock``), or the subset ``only``."""
    by_name = {s.name: s for s in specs}
    if only:
        unknown = [n for n in only if n not in by_name]
        if unknown:
            raise ValueError(f"unknown node(s) {unknown}; the graph has {sorted(by_name)}")
        mock_needed = [n for n in only if by_name[n].mock_only and not mock]
        if mock_needed:
            raise ValueError(f"{mock_needed} are started only with --mock")
        return [s for s in specs if s.name in set(only)]
    return [s for s in specs if mock or not s.mock_only]


def _ros_value(value: Any) -> str:
    """A parameter value in ``-p key:=value`` syntax (YAML, as ``ros2 run`` parses it)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_ros_value(v) for v in value) + "]"
    return str(value)


def node_command(spec: NodeSpec, cfg_dir: Path, warn=lambda msg: None) -> list[str]:
    """argv that starts ``spec``: its executable with remapped name, parameter files, overrides."""
    exe = Path(sys.executable).parent / spec.executable
    exe_path = str(exe) if exe.exists() else shutil.which(spec.executable)
    if exe_path is None:
        raise FileNotFoundError(
            f"executable {spec.executable!r} of node {spec.name!r} not found next to {sys.executable} nor on PATH"
        )
    argv = [exe_path, "--ros-args", "-r", f"__node:={spec.name}"]
    for fname in spec.params:
        path = cfg_dir / fname
        if path.is_file():
            argv += ["--params-file", str(path)]
        else:
            warn(f"{spec.name}: no parameter file {path}; the node uses its built-in defaults")
    for key, value in spec.parameters.items():
        argv += ["-p", f"{key}:={_ros_value(value)}"]
    return argv


def stop_process_group(
    proc: subprocess.Popen, sigint_wait_s: float = 10.0, term_wait_s: float = 3.0, kill_wait_s: float = 3.0
) -> int | None:
    """Stop a process started with ``start_new_session=True`` and its children: SIGINT (a
    node's clean shutdown), then SIGTERM, then SIGKILL, each given its wait [s]."""
    for sig, wait in ((signal.SIGINT, sigint_wait_s), (signal.SIGTERM, term_wait_s), (signal.SIGKILL, kill_wait_s)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue
    return proc.poll()


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM it when the launcher dies, even by SIGKILL (Linux),
    so a killed launcher leaves no orphan nodes (they run in sessions of their own)."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


PROCESS_STATUS_PREFIX = "mannequin_launch: "
"""Name prefix of the launcher's per-node ``/diagnostics`` statuses; the hardware_id is the node's name."""


class ProcessMonitor:
    """The launcher's ROS node while it supervises: every ``period_s`` and at once when a node's
    state changes, a DiagnosticArray on ``/diagnostics`` with one status per node process,
    ``mannequin_launch: <node>``: OK "running (pid N)", ERROR "exited with code C; ..." (what
    the launcher does about it). shape_commander ends the stage a dead node was serving."""

    def __init__(self, period_s: float = 1.0) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        self.period_s = float(period_s)
        self._ctx = Context()
        rclpy.init(context=self._ctx, signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node("mannequin_launch", context=self._ctx, start_parameter_services=False)
        self._pub = self._node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._last: dict[str, tuple[bool, str]] = {}
        self._sent_at = -float("inf")

    def update(self, states: dict[str, tuple[bool, str]]) -> bool:
        """Publish ``states`` ({node: (running, message)}) if they changed or ``period_s`` has
        passed; True when published."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

        now = time.monotonic()
        if states == self._last and now - self._sent_at < self.period_s:
            return False
        arr = DiagnosticArray()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        for name, (running, message) in states.items():
            arr.status.append(
                DiagnosticStatus(
                    level=DiagnosticStatus.OK if running else DiagnosticStatus.ERROR,
                    name=PROCESS_STATUS_PREFIX + name,
                    hardware_id=name,
                    message=message,
                )
            )
        self._pub.publish(arr)
        self._last, self._sent_at = dict(states), now
        return True

    def close(self) -> None:
        import rclpy

        self._node.destroy_node()
        rclpy.try_shutdown(context=self._ctx)


class GraphProcesses:
    """The running node processes, their prefixed output, readiness and shutdown."""

    def __init__(self, specs: Sequence[NodeSpec], cfg_dir: Path, out=sys.stdout) -> None:
        self.specs = list(specs)
        self.cfg_dir = cfg_dir
        self.out = out
        self._out_lock = threading.Lock()
        self.procs: dict[str, subprocess.Popen] = {}
        self._pumps: list[threading.Thread] = []

    def say(self, text: str, name: str = "mannequin_launch") -> None:
        with self._out_lock:
            self.out.write(f"[{name}] {text}\n")
            self.out.flush()

    def _pump(self, name: str, stream) -> None:
        for raw in iter(stream.readline, b""):
            self.say(raw.decode(errors="replace").rstrip("\n"), name)
        stream.close()

    def start(self, specs: Sequence[NodeSpec]) -> None:
        """Start ``specs`` (a subset of the graph's nodes, in order)."""
        env = dict(os.environ, PYTHONUNBUFFERED="1", MANNEQUIN_CONFIG_DIR=str(self.cfg_dir))
        self._env = env
        commands = {s.name: node_command(s, self.cfg_dir, self.say) for s in specs}
        for spec in specs:
            proc = subprocess.Popen(
                commands[spec.name],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
                preexec_fn=_die_with_parent,
            )
            self.procs[spec.name] = proc
            pump = threading.Thread(target=self._pump, args=(spec.name, proc.stdout), daemon=True)
            pump.start()
            self._pumps.append(pump)
            self.say(f"started {spec.name} (pid {proc.pid}): {' '.join(commands[spec.name])}")

    def restart(self, spec: NodeSpec) -> None:
        """Start ``spec`` again (its process exited); its output keeps its prefix."""
        command = node_command(spec, self.cfg_dir, self.say)
        proc = subprocess.Popen(
            command,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=self._env,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        self.procs[spec.name] = proc
        pump = threading.Thread(target=self._pump, args=(spec.name, proc.stdout), daemon=True)
        pump.start()
        self._pumps.append(pump)

    def supervise(self, stop: threading.Event, poll_s: float = 0.1, monitor: ProcessMonitor | None = None) -> int:
        """Until ``stop`` or no node is left: restart dead nodes by their respawn policy,
        report the others (the rest keeps running), and keep ``monitor``'s statuses current.
        Returns 1 if a node was lost, else 0."""
        specs = {s.name: s for s in self.specs}
        restarts = {n: 0 for n in specs}
        lost: set[str] = set()
        due: dict[str, float] = {}  # node -> monotonic time of its restart
        exited: dict[str, str] = {}  # node -> why it is not running (while lost or respawn is due)
        while not stop.is_set():
            for name, rc in self.dead():
                if name in lost or name in due:
                    continue
                spec = specs[name]
                if spec.respawn and restarts[name] < spec.respawn_max:
                    restarts[name] += 1
                    due[name] = time.monotonic() + spec.respawn_delay_s
                    exited[name] = (
                        f"exited with code {rc}; respawning in {spec.respawn_delay_s:g} s "
                        f"({restarts[name]}/{spec.respawn_max})"
                    )
                    self.say(
                        f"{name} exited unexpectedly with code {rc}; respawning in "
                        f"{spec.respawn_delay_s:g} s ({restarts[name]}/{spec.respawn_max})"
                    )
                else:
                    lost.add(name)
                    why = f"respawn limit {spec.respawn_max} reached" if spec.respawn else "respawn off"
                    exited[name] = f"exited with code {rc} ({why}); not running"
                    self.say(f"{name} exited unexpectedly with code {rc} ({why}); the rest of the graph keeps running")
            for name, when in list(due.items()):
                if time.monotonic() >= when:
                    due.pop(name)
                    try:
                        self.restart(specs[name])
                        exited.pop(name, None)
                        self.say(f"respawned {name} (pid {self.procs[name].pid})")
                    except OSError as exc:
                        lost.add(name)
                        exited[name] = f"cannot respawn: {exc}; not running"
                        self.say(f"cannot respawn {name}: {exc}")
            if monitor is not None:
                monitor.update(
                    {n: (n not in exited, exited.get(n) or f"running (pid {p.pid})") for n, p in self.procs.items()}
                )
            if len(lost) == len(self.procs):
                self.say("no node left running")
                break
            stop.wait(poll_s)
        return 1 if lost else 0

    def dead(self) -> list[tuple[str, int]]:
        """(name, exit code) of every node that has exited."""
        return [(n, p.returncode) for n, p in self.procs.items() if p.poll() is not None]

    def wait_ready(self, specs: Sequence[NodeSpec], timeout_s: float, stop: threading.Event) -> bool:
        """Poll the ROS graph until every node of ``specs`` is ready; False if a started node
        died, time ran out or ``stop`` was set (each case is reported)."""
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        ctx = Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("mannequin_launch", context=ctx, start_parameter_services=False)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        pending = {s.name: s for s in specs}
        lifecycle_clients = {}
        try:
            from lifecycle_msgs.srv import GetState

            for s in specs:
                if s.ready_lifecycle:
                    lifecycle_clients[s.name] = node.create_client(GetState, f"/{s.name}/get_state")
            state_futures: dict[str, Any] = {}
            deadline = time.monotonic() + timeout_s
            while pending:
                if stop.is_set():
                    return False
                if self.dead():
                    for name, code in self.dead():
                        self.say(f"{name} exited with code {code} before it was ready")
                    return False
                if time.monotonic() > deadline:
                    self.say(f"not ready after {timeout_s:.0f} s: {sorted(pending)}")
                    return False
                advertised = {n for n, _ in node.get_service_names_and_types()}
                for name, spec in list(pending.items()):
                    ok = all(srv in advertised for srv in spec.ready_services)
                    if ok and spec.ready_lifecycle:
                        ok = False
                        fut = state_futures.get(name)
                        if fut is None and lifecycle_clients[name].service_is_ready():
                            state_futures[name] = lifecycle_clients[name].call_async(GetState.Request())
                        elif fut is not None and fut.done():
                            state_futures.pop(name)
                            res = fut.result()
                            ok = res is not None and res.current_state.label == "active"
                    if ok:
                        pending.pop(name)
                        self.say(f"{name} ready")
                executor.spin_once(timeout_sec=0.1)
            return True
        finally:
            executor.shutdown(timeout_sec=1.0)
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)

    def shutdown(self, grace_s: float) -> None:
        """SIGINT every live node (reverse start order), SIGKILL what outlives ``grace_s``."""
        live = [(n, p) for n, p in reversed(list(self.procs.items())) if p.poll() is None]
        for name, proc in live:
            self.say(f"stopping {name} (SIGINT)")
            try:
                os.killpg(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        for name, proc in live:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.say(f"{name} still running after {grace_s:.1f} s: SIGKILL")
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait()
        for pump in self._pumps:
            pump.join(timeout=2.0)


def with_device_dir(specs: Sequence[NodeSpec], device_dir: str) -> list[NodeSpec]:
    """``specs`` with ``device_dir`` set on mock_hardware and the drivers (mock_only or
    lifecycle nodes) that do not set it themselves: one graph's emulated boards and its
    drivers meet in a directory no other graph uses."""
    from dataclasses import replace

    out = []
    for s in specs:
        if (s.mock_only or s.ready_lifecycle) and "device_dir" not in s.parameters:
            s = replace(s, parameters={**s.parameters, "device_dir": device_dir})
        out.append(s)
    return out


def with_hardware_profile(specs: Sequence[NodeSpec], profile: str) -> list[NodeSpec]:
    """``specs`` with ``hardware_profile`` set on the drivers (lifecycle nodes) that do not set it
    themselves (``hardware.<profile>.yaml`` merged over hardware.yaml: the robot PC's devices)."""
    from dataclasses import replace

    return [
        replace(s, parameters={**s.parameters, "hardware_profile": profile})
        if s.ready_lifecycle and "hardware_profile" not in s.parameters
        else s
        for s in specs
    ]


def launch_node_arguments(spec: NodeSpec, config: Path, hardware: str = "") -> dict[str, Any]:
    """launch_ros keyword arguments of one graph node (the launch file makes a ``LifecycleNode``
    of a lifecycle node, else a ``Node``, and conditions a ``mock_only`` one on ``mock:=``):
    package, executable, name, output, the parameter files of ``config`` that exist then the
    overrides (the drivers' ``hardware_profile`` from ``hardware:=``), and the respawn policy."""
    files = [str(Path(config) / f) for f in spec.params if (Path(config) / f).is_file()]
    if hardware:
        spec = with_hardware_profile([spec], hardware)[0]
    kw: dict[str, Any] = {
        "package": "mannequin",
        "executable": spec.executable,
        "name": spec.name,
        "output": "screen",
        "parameters": files + ([dict(spec.parameters)] if spec.parameters else []),
    }
    if spec.ready_lifecycle:
        kw["namespace"] = ""
    if spec.respawn:
        kw.update(respawn=True, respawn_delay=float(spec.respawn_delay_s), respawn_max_retries=int(spec.respawn_max))
    return kw


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mannequin_launch", description="Start the mannequin node graph (config/graph.yaml) without ros2 launch."
    )
    parser.add_argument("--mock", action="store_true", help="also start mock_hardware (emulated boards and scanner)")
    parser.add_argument("--only", metavar="NAMES", help="comma-separated subset of the graph's nodes to start")
    parser.add_argument(
        "--config-dir", type=Path, help="config directory (default: the package's config/, or $MANNEQUIN_CONFIG_DIR)"
    )
    parser.add_argument(
        "--grace",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds between SIGINT and SIGKILL at shutdown (default 10)",
    )
    parser.add_argument("--ready-timeout", type=float, metavar="S", help="override graph.yaml's ready_timeout_s")
    parser.add_argument(
        "--device-dir",
        type=Path,
        metavar="DIR",
        help="with --mock: directory of the emulated boards' device links, passed to mock_hardware "
        "and the drivers as device_dir (default: a new directory per graph, removed at exit)",
    )
    parser.add_argument(
        "--hardware",
        metavar="PROFILE",
        help="hardware profile of the drivers: config/hardware.<PROFILE>.yaml merged over hardware.yaml "
        "(robot: the robot PC's serial devices)",
    )
    parser.add_argument("--list", action="store_true", help="print the node commands and exit")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.config_dir is not None:
        os.environ["MANNEQUIN_CONFIG_DIR"] = str(args.config_dir.resolve())
    try:
        cfg = config_dir()
        specs, timeout_s = load_graph()
        only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
        selected = select_nodes(specs, mock=args.mock, only=only)
        if args.grace < 0:
            raise ValueError(f"--grace must be >= 0, got {args.grace}")
        if args.ready_timeout is not None:
            if not args.ready_timeout > 0:
                raise ValueError(f"--ready-timeout must be > 0, got {args.ready_timeout}")
            timeout_s = args.ready_timeout
        if args.device_dir is not None and not args.mock:
            raise ValueError("--device-dir needs --mock")
        if args.hardware:
            if args.mock:
                raise ValueError("--hardware is the real boards' profile: it does not go with --mock")
            from mannequin.hardware.config import profile_path

            profile_path(args.hardware)  # ValueError naming the profiles there
            selected = with_hardware_profile(selected, args.hardware)
        made_dir = None
        if args.mock:
            if args.device_dir is None and not args.list:
                import getpass
                import tempfile

                made_dir = tempfile.mkdtemp(prefix=f"mannequin_{getpass.getuser()}_devices_")
            selected = with_device_dir(selected, str(args.device_dir or made_dir or "<per-graph directory>"))
        if args.list:
            for s in selected:
                print(" ".join(node_command(s, cfg, lambda m: print(f"# {m}"))))
            return 0
    except (ValueError, FileNotFoundError) as exc:
        print(f"mannequin_launch: error: {exc}", file=sys.stderr)
        return 2

    stop = threading.Event()
    received: list[int] = []

    def on_signal(signum, _frame) -> None:
        received.append(signum)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    graph = GraphProcesses(selected, cfg)
    code = 0
    try:
        # Emulated hardware first: the drivers' first configure then finds their devices.
        waves = [w for w in ([s for s in selected if s.mock_only], [s for s in selected if not s.mock_only]) if w]
        deadline = time.monotonic() + timeout_s
        for wave in waves:
            try:
                graph.start(wave)
            except OSError as exc:  # an executable missing or not runnable
                graph.say(f"error: {exc}")
                return 2  # the finally clause stops what already started
            if not graph.wait_ready(wave, max(0.1, deadline - time.monotonic()), stop):
                code = 0 if stop.is_set() else 1
                break
        else:
            graph.say(f"graph ready: {', '.join(s.name for s in selected)}")
        if code == 0 and not stop.is_set() and len(graph.procs) == len(selected):
            monitor = None
            try:
                monitor = ProcessMonitor()
            except Exception as exc:  # noqa: BLE001 - supervising goes on without the statuses
                graph.say(f"no /diagnostics of the node processes: {exc}")
            try:
                code = graph.supervise(stop, monitor=monitor)
            finally:
                if monitor is not None:
                    monitor.close()
        if received:
            graph.say(f"received {signal.Signals(received[0]).name}: shutting down")
    finally:
        graph.shutdown(args.grace)
        for s, handler in previous.items():
            signal.signal(s, handler)
        if made_dir is not None:
            shutil.rmtree(made_dir, ignore_errors=True)
    graph.say("all nodes stopped" + ("" if code == 0 else f"; exit code {code}"))
    return code


if __name__ == "__main__":
    sys.exit(main())
