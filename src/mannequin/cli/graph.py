"""Start and stop the node graph on mock hardware from a private copy of ``config/``.

Used by ``mannequin demo`` and the integration tests: the copy puts every device path, trial
file and bag under one directory, so a demo or a test never touches another run's ptys or
bags, and it runs in its own ROS domain (localhost only).
"""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml

ESSENTIAL = ("mock_hardware", "actuator_driver", "stepper_driver", "jamming_controller", "shape_commander")
OPTIONAL = ("trial_recorder", "scan_evaluator", "deformation_predictor")


def prepare_config(
    root: Path,
    commander: dict | None = None,
    recorder: dict | None = None,
    hardware: dict | None = None,
    predictor: dict | None = None,
    mock: dict | None = None,
) -> Path:
    """Copy the package's config/ to ``root/config`` with paths under ``root``; returns that dir.

    ``commander`` / ``recorder``: ros__parameters overrides of shape_commander / trial_recorder;
    ``hardware``: dict merged recursively over hardware.yaml (e.g. faster emulated motion);
    ``predictor``: ros__parameters overrides of deformation_predictor (e.g. its scene);
    ``mock``: ros__parameters overrides of mock_hardware (e.g. the simulated robot's fidelity).
    """
    from mannequin.config import config_dir
    from mannequin.hardware.config import merge

    root = Path(root).resolve()
    dst = root / "config"
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(config_dir(), dst)
    hw_path = dst / "hardware.yaml"
    hw = yaml.safe_load(hw_path.read_text())
    dev = root / "dev"
    for name, board in hw.get("boards", {}).items():
        board["device"] = str(dev / name)
    # a busy machine (CI, several test sessions) delays replies: more patience than on the
    # robot PC, so a slow reply is not taken for a dead board
    hw = merge(hw, {"serial": {"timeout_s": 0.2, "retries": 3}})
    if hardware:
        hw = merge(hw, hardware)
    hw_path.write_text(yaml.safe_dump(hw, sort_keys=False))
    # the motion drivers poll at the required minimum rate: at 100 Hz an idle mock graph keeps
    # most of a core busy polling its emulated boards
    for driver in ("actuator_driver", "stepper_driver"):
        _patch_params(dst / f"{driver}.yaml", driver, {"state_rate_hz": 50.0})
    _patch_params(
        dst / "shape_commander.yaml", "shape_commander", {"trial_root": str(root / "trials"), **(commander or {})}
    )
    _patch_params(dst / "trial_recorder.yaml", "trial_recorder", {"bag_root": str(root / "bags"), **(recorder or {})})
    if predictor:
        _patch_params(dst / "deformation_predictor.yaml", "deformation_predictor", predictor)
    # the scan and the heat map a trial asks for land beside the commander's trial files
    _patch_params(dst / "mock_hardware.yaml", "mock_hardware", {"results_dir": str(root / "trials"), **(mock or {})})
    _patch_params(dst / "scan_evaluator.yaml", "scan_evaluator", {"results_dir": str(root / "trials")})
    return dst


def _patch_params(path: Path, node: str, values: dict) -> None:
    data = yaml.safe_load(path.read_text()) if path.exists() else {}
    data = data or {}
    data.setdefault(node, {}).setdefault("ros__parameters", {}).update(values)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def fresh_domain() -> str:
    """A ROS domain id away from the test sessions' 1..101 and from every domain a process
    of this machine runs in (several developers' graphs at once)."""
    used = set()
    for env in Path("/proc").glob("[0-9]*/environ"):
        try:
            for item in env.read_bytes().split(b"\0"):
                if item.startswith(b"ROS_DOMAIN_ID="):
                    used.add(item.split(b"=", 1)[1].decode(errors="replace"))
        except OSError:  # gone, or another user's
            continue
    free = [d for d in range(110, 201) if str(d) not in used] or list(range(110, 201))
    return str(random.SystemRandom().choice(free))


class MockGraph:
    """``mannequin_launch --mock --only ...`` as a child process with its log in a file."""

    def __init__(
        self,
        config: Path,
        log_path: Path,
        nodes=ESSENTIAL + OPTIONAL,
        ready_timeout_s: float = 150.0,
        env: dict | None = None,
    ) -> None:
        self.config, self.log_path = Path(config), Path(log_path)
        self.nodes = list(nodes)
        self.ready_timeout_s = float(ready_timeout_s)
        self.env = dict(os.environ if env is None else env)
        self.proc: subprocess.Popen | None = None
        self._log = None

    def start(self) -> MockGraph:
        exe = Path(sys.executable).parent / "mannequin_launch"
        argv = [str(exe)] if exe.exists() else [sys.executable, "-m", "mannequin.launching"]
        argv += [
            "--mock",
            "--only",
            ",".join(self.nodes),
            "--config-dir",
            str(self.config),
            "--device-dir",
            str(self.config.parent / "dev"),  # where prepare_config put the boards
            "--ready-timeout",
            f"{self.ready_timeout_s:.0f}",
            "--grace",
            "5",
        ]
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            argv, stdout=self._log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True
        )
        return self

    def log(self) -> str:
        if self._log:
            self._log.flush()
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def wait_ready(self, timeout_s: float | None = None) -> tuple[bool, str]:
        """(True, "") when the launcher says the graph is ready; (False, reason) when it exits
        or time runs out. The reason names a node that died, when one did."""
        deadline = time.monotonic() + (timeout_s or self.ready_timeout_s + 10.0)
        while time.monotonic() < deadline:
            text = self.log()
            if "graph ready" in text:
                return True, ""
            if self.proc.poll() is not None:
                return False, self.failure(text)
            time.sleep(0.3)
        return False, f"graph not ready after {timeout_s or self.ready_timeout_s:.0f} s"

    def failure(self, text: str | None = None) -> str:
        text = self.log() if text is None else text
        m = re.search(r"\] (\w+) exited (?:with code|unexpectedly with code) (-?\d+)", text)
        if m:
            return f"node {m.group(1)} exited with code {m.group(2)}"
        m = re.search(r"not ready after .*", text)
        return m.group(0) if m else f"launcher exited with code {self.proc.returncode}"

    def dead_node(self) -> str | None:
        m = re.search(r"\] (\w+) exited (?:with code|unexpectedly with code)", self.log())
        return m.group(1) if m else None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> int | None:
        if self.proc is None:
            return None
        from mannequin.launching import stop_process_group

        stop_process_group(self.proc, 20.0, 5.0, 5.0)
        if self._log:
            self._log.close()
            self._log = None
        return self.proc.returncode


def start_graph(root: Path, log, budget_s: float, **prepare) -> tuple[MockGraph | None, list[str], str]:
    """Start the mock graph, dropping an optional node that dies at start-up (once per node).

    Returns (graph or None, nodes started, reason when None). ``log(str)`` reports progress.
    """
    cfg = prepare_config(root, **prepare)
    nodes = list(ESSENTIAL + OPTIONAL)
    t0 = time.monotonic()
    while True:
        remaining = budget_s - (time.monotonic() - t0)
        if remaining < 20:
            return None, nodes, "no time left to start the graph"
        g = MockGraph(cfg, root / "graph.log", nodes, ready_timeout_s=min(150.0, remaining - 5)).start()
        ok, why = g.wait_ready()
        if ok:
            return g, nodes, ""
        dead = g.dead_node()
        g.stop()
        if dead in OPTIONAL and dead in nodes:
            log(f"{dead} failed at start-up ({why}); starting the graph without it")
            nodes.remove(dead)
            continue
        return None, nodes, why
