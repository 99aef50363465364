"""``mannequin demo``: the graph on mock hardware imitates a population body, records the trial,
prints the result table, writes plots into ``--out``, and exits by itself.

It runs the largest real end-to-end path that exists and says what it ran:

1. graph path: start ``mannequin_launch --mock`` (own ROS domain, localhost only), wait for
   ``/imitate``, run a recorded trial through :class:`mannequin.client.Mannequin`, capture and
   evaluate a scan for the heat map, stop the graph;
2. if the graph cannot run (launcher or a node missing, or it does not come up), the same
   pipeline in-process on the ROS-free cores (body model -> planner -> predictor -> simulated
   scan -> registration), each step reported as ran / skipped with the reason.

Every wait has a deadline inside ``--budget`` seconds, so the demo always exits.
Exit code 0 when a pipeline ran to its end, 1 when a step failed, 3 when nothing could run.
"""
from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Step:
    name: str
    status: str  # ran | skipped | failed
    detail: str
    time_s: float = 0.0


@dataclass
class DemoLog:
    steps: list[Step] = field(default_factory=list)

    def add(self, name: str, status: str, detail: str, time_s: float = 0.0) -> Step:
        s = Step(name, status, detail, time_s)
        self.steps.append(s)
        print(f"demo: {name:<14s} {status.upper():<7s} {detail}" + (f" ({time_s:.1f} s)" if time_s else ""),
              file=sys.stderr, flush=True)
        return s

    def summary(self) -> str:
        from mannequin.cli.main import table

        return table([(s.name, s.status, f"{s.time_s:.1f}", s.detail) for s in self.steps],
                     ("step", "status", "time s", "detail"))


def demo_body(seed: int):
    """A population body (mesh in metres, its parameters): the sampler if it exists, else the model average."""
    from mannequin.geometry.body import BodyModel

    model = BodyModel()
    params, how = None, ""
    try:
        from mannequin.geometry import population  # the geometry helper's sampler

        sample = population.sample_population(1, seed=seed)
        params = sample[0] if isinstance(sample, (list, tuple)) else sample
        how = f"population sample (seed {seed})"
    except (ImportError, AttributeError) as exc:
        params = {"gender": 0.5}
        how = f"average body (population sampler not available: {exc})"
    return model.body(params), params, how


def _fresh_domain() -> str:
    return str(random.SystemRandom().randint(110, 200))  # away from the tests' 1..101


def run_demo(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = DemoLog()
    t0 = time.monotonic()
    budget = float(args.budget)
    rc = None
    if not args.offline:
        rc = _graph_demo(out, args, log, t0, budget)
    if rc is None:
        rc = _offline_demo(out, args, log, t0, budget)
    print("\n" + log.summary())
    (out / "demo_steps.json").write_text(json.dumps([s.__dict__ for s in log.steps], indent=2))
    print(f"\ndemo: results in {out.resolve()} (exit {rc}, {time.monotonic() - t0:.1f} s)")
    return rc


# ----------------------------------------------------------------------------- graph path


def _graph_demo(out: Path, args, log: DemoLog, t0: float, budget: float) -> int | None:
    """Run a trial on the mock graph; None when the graph path cannot run (fall back)."""
    try:
        import mannequin.launching  # noqa: F401 - the project's launcher
        import mannequin.nodes.shape_commander  # noqa: F401
    except ImportError as exc:
        log.add("graph", "skipped", f"cannot start the graph: {exc}")
        return None
    from mannequin.cli.main import print_imitation
    from mannequin.client import GraphUnavailable, Mannequin

    os.environ["ROS_DOMAIN_ID"] = _fresh_domain()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    graph_log = open(out / "graph.log", "wb")
    exe = Path(sys.executable).parent / "mannequin_launch"
    argv = [str(exe)] if exe.exists() else [sys.executable, "-m", "mannequin.launching"]
    t = time.monotonic()
    proc = subprocess.Popen([*argv, "--mock"], stdout=graph_log, stderr=subprocess.STDOUT,
                            env=dict(os.environ), start_new_session=True)
    log.add("graph", "ran", f"mannequin_launch --mock, ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, "
                            f"log {out / 'graph.log'}")
    try:
        with Mannequin(node_name="mannequin_demo", timeout_s=20.0) as robot:
            try:
                robot.wait_until_ready(("/plan", "/imitate", "/estop"), timeout_s=min(60.0, budget / 3))
            except GraphUnavailable as exc:
                log.add("graph_up", "failed", f"{exc}; see {out / 'graph.log'}", time.monotonic() - t)
                return None
            log.add("graph_up", "ran", "commander ready", time.monotonic() - t)
            mesh, params, how = demo_body(args.seed)
            target = out / "target.ply"
            mesh.export(target)
            log.add("body", "ran", f"{how}: {len(mesh.vertices)} vertices -> {target}")
            t = time.monotonic()
            remaining = budget - (time.monotonic() - t0) - 15.0

            def progress(fb):
                print(f"  [{fb.stage_index}/{fb.stage_count}] {fb.stage:<9s} {fb.progress * 100:5.1f}% {fb.detail}",
                      file=sys.stderr, flush=True)

            handle = robot.imitate(str(target), record=True, wait=False, feedback_callback=progress)
            try:
                result = handle.result(max(remaining, 10.0)) if hasattr(handle, "result") else handle
            except GraphUnavailable:
                handle.cancel()
                log.add("imitate", "failed", f"no result within the demo budget; canceled", time.monotonic() - t)
                return 1
            log.add("imitate", "ran" if result.success else "failed", result.message, time.monotonic() - t)
            print_imitation(result)
            (out / "result.json").write_text(json.dumps(_jsonable(result), indent=2))
            _plot_regions(out / "regions.png", result.planned_regions, result.achieved_regions)
            log.add("plots", "ran", f"{out / 'regions.png'}")
            if result.success and not result.canceled:
                t = time.monotonic()
                try:
                    cap = robot.capture(str((out / "scan.ply").resolve()), random_pose=True)
                    ev = robot.evaluate(out / "scan.ply", target, heatmap_path=str(out / "heatmap.png"))
                    log.add("heatmap", "ran" if ev.success else "failed",
                            f"{ev.heatmap_path or ev.message}", time.monotonic() - t)
                except (GraphUnavailable, ValueError) as exc:
                    log.add("heatmap", "failed", str(exc), time.monotonic() - t)
            return 0 if result.success else 1
    finally:
        _stop_process(proc)
        graph_log.close()
        log.add("graph_down", "ran", f"graph stopped (exit {proc.returncode})")


def _stop_process(proc: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGINT, 10.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
        if proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue


def _jsonable(obj):
    from mannequin.cli.main import _jsonable as j

    return j(obj)


# ----------------------------------------------------------------------------- offline path


def _offline_demo(out: Path, args, log: DemoLog, t0: float, budget: float) -> int:
    """The pipeline in-process on the ROS-free cores, as far as they exist."""
    t = time.monotonic()
    mesh, params, how = demo_body(args.seed)
    target = out / "target.ply"
    mesh.export(target)
    log.add("body", "ran", f"{how}: {len(mesh.vertices)} vertices -> {target}", time.monotonic() - t)

    skin_v, skin_f, what = None, None, ""
    t = time.monotonic()
    try:
        from mannequin.planning import plan_for_mesh

        plan = plan_for_mesh(mesh.vertices, mesh.faces)
        log.add("plan", "ran", f"predicted error mean {plan.predicted.mean_m * 1e3:.2f} mm, "
                               f"p95 {plan.predicted.p95_m * 1e3:.2f} mm, max {plan.predicted.max_m * 1e3:.2f} mm",
                time.monotonic() - t)
        skin_v, skin_f, what = plan.skin_vertices_m, plan.skin_faces, "predicted robot skin"
        (out / "plan.json").write_text(json.dumps(_jsonable(plan.to_dict()), indent=2))
        _plot_regions(out / "regions.png", plan.predicted.region_list(), [])
    except Exception as exc:  # noqa: BLE001 - report what is missing, run the rest
        log.add("plan", "skipped", f"planner not available: {type(exc).__name__}: {exc}", time.monotonic() - t)

    if skin_v is None:
        # Nothing can shape the robot yet: measure the scan + registration chain on the target itself.
        skin_v, skin_f, what = mesh.vertices, mesh.faces, "target itself (no robot prediction)"
    t = time.monotonic()
    try:
        from mannequin.hardware.scanner import ScannerConfig, simulate_scan

        scan = simulate_scan(skin_v, skin_f, ScannerConfig(spacing_m=0.002, seed=args.seed))
        import trimesh

        trimesh.PointCloud(scan.points).export(out / "scan.ply")
        log.add("scan", "ran", f"simulated scan of the {what}: {len(scan.points)} points, random pose",
                time.monotonic() - t)
    except Exception as exc:  # noqa: BLE001
        log.add("scan", "failed", f"{type(exc).__name__}: {exc}", time.monotonic() - t)
        traceback.print_exc()
        return 1
    t = time.monotonic()
    try:
        from mannequin.registration import evaluate

        ev = evaluate(scan.points, mesh.vertices, mesh.faces, heatmap_path=str(out / "heatmap.png"))
        m = ev.metrics.scan_to_target
        log.add("evaluate", "ran", f"scan -> target mean {m.mean_m * 1e3:.2f} mm, p95 {m.p95_m * 1e3:.2f} mm, "
                                   f"max {m.max_m * 1e3:.2f} mm; heat map {ev.heatmap_path}", time.monotonic() - t)
    except Exception as exc:  # noqa: BLE001
        log.add("evaluate", "failed", f"{type(exc).__name__}: {exc}", time.monotonic() - t)
        traceback.print_exc()
        return 1
    log.add("record", "skipped", "no graph: nothing to record (the trial recorder records a running graph)")
    return 0


def _plot_regions(path: Path, planned, achieved) -> None:
    """Bar chart of the p95 / max error per region [mm], planned next to achieved."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r.region for r in planned] or [r.region for r in achieved]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    x = np.arange(len(names))
    width = 0.2
    for k, (label, regions) in enumerate((("planned", planned), ("achieved", achieved))):
        by = {r.region: r for r in regions}
        if not by:
            continue
        ax.bar(x + (2 * k - 1) * width, [by[n].p95_m * 1e3 if n in by else math.nan for n in names], width,
               label=f"{label} p95")
        ax.bar(x + 2 * k * width, [by[n].max_m * 1e3 if n in by else math.nan for n in names], width,
               label=f"{label} max", alpha=0.6)
    ax.set_xticks(x, names)
    ax.set_ylabel("error [mm]")
    ax.set_title("shape error per region")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
