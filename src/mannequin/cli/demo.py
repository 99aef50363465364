"""``mannequin demo``: the graph on mock hardware imitates a body, records the trial, prints the
result table, writes plots into ``--out``, and exits by itself.

It runs the largest real end-to-end path that exists and says what it ran (``demo_steps.json``):

1. graph path: ``mannequin_launch --mock`` from a private copy of config/ (own ROS domain,
   ptys, bags under ``--out``); an optional node that dies at start-up is dropped and named;
   one recorded ``/imitate`` trial through :class:`mannequin.client.Mannequin`, with the closed
   loop (``DEMO_ROUNDS`` scan rounds at most: the plan's, then corrections from the scan; the
   table shows each round, open loop and closed loop, and ``rounds.png`` plots them). When the graph
   has no ``/scanner/capture`` the trial stops after settle and the demo scans itself: the
   *measured* joint positions (mock hardware) -> the predictor's skin -> the simulated scanner
   -> ``/scan/evaluate``, and says so;
2. offline path (``--offline``, or when the graph cannot start): the same pipeline in-process
   on the ROS-free cores.

The target: a population body (``geometry.body.sample_population``) when it lies on the
robot's skin; while the predictor runs on its stand-in scene (not the shoulder skin), the
stand-in skin shaped by strokes drawn from the design's population stroke range
(robot.yaml ``population_stroke_p05_m .. p95_m``) and platforms from the population body's
shoulder width, and the demo says that too.

Every wait has a deadline inside ``--budget`` seconds. Exit code 0 when a pipeline ran to its
end, 1 when a step failed, 3 when the graph could not be reached.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mannequin.cli.output import jsonable
from mannequin.plotting import pyplot, save


@dataclass
class Step:
    name: str
    status: str  # ran | skipped | failed
    detail: str
    time_s: float = 0.0


@dataclass
class DemoLog:
    steps: list = field(default_factory=list)

    def add(self, name: str, status: str, detail: str, time_s: float = 0.0) -> Step:
        s = Step(name, status, detail, float(time_s))
        self.steps.append(s)
        print(
            f"demo: {name:<12s} {status.upper():<7s} {detail}" + (f" ({time_s:.1f} s)" if time_s else ""),
            file=sys.stderr,
            flush=True,
        )
        return s

    def say(self, text: str) -> None:
        print(f"demo: {text}", file=sys.stderr, flush=True)

    def summary(self) -> str:
        from mannequin.cli.output import table

        return table(
            [(s.name, s.status, f"{s.time_s:.1f}", s.detail) for s in self.steps],
            ("step", "status", "time s", "detail"),
        )


def run_demo(args) -> int:
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    log = DemoLog()
    t0 = time.monotonic()
    rc = None
    if not args.offline:
        rc = _graph_demo(out, args, log, t0)
    if rc is None:
        rc = _offline_demo(out, args, log)
    print("\nwhat the demo ran:\n" + log.summary())
    (out / "demo_steps.json").write_text(json.dumps([vars(s) for s in log.steps], indent=2))
    print(f"\ndemo: results in {out} (exit {rc}, {time.monotonic() - t0:.1f} s)")
    return rc


# ----------------------------------------------------------------------------- target


DEMO_ROUNDS = 3  # scan rounds at most (loop.max_rounds): the plan's and two corrections
# predictor level of the simulated robot behind the mock scanner (its skin settling from its last
# state, config/mock_hardware.yaml) and of the predict stage's check (the predictor's budgeted pass);
# a cold coupled solve of the shell skin takes ~14 s on a 2-core machine, the reference ~75 s
DEMO_ROBOT_FIDELITY = "fem_pass"
STAND_IN_SCENES = ("shoulder_like", "square")  # physics.predictor scenes that are not the shoulder skin


def population_body(seed: int):
    """(sex, params, mesh) of one population body."""
    from mannequin.geometry.body import BodyModel, sample_population

    sex, params = sample_population(2, seed=seed)[seed % 2]  # both sexes alternate with the seed
    return sex, params, BodyModel().body(params)


def demo_target(model, seed: int, log: DemoLog):
    """(Target, description): a population body on the robot, else the stand-in target."""
    from mannequin.planning import check_near_robot, target_from_mesh

    sex, params, mesh = population_body(seed)
    if model.name not in STAND_IN_SCENES:
        body = target_from_mesh(mesh.vertices, mesh.faces, f"population body (seed {seed}, {sex})", params)
        check_near_robot(body, model.b)
        return body, f"population body (seed {seed}, {sex}), {len(mesh.vertices)} vertices"
    log.say(
        f"the predictor runs on its stand-in scene {model.name!r}, not the shoulder skin: "
        "a population body is not a target of this robot model"
    )
    from mannequin.config import load_yaml
    from mannequin.geometry.measure import shoulder_width

    robot = load_yaml("robot.yaml")
    rng = np.random.default_rng(seed)
    acts = robot["actuators"]
    strokes = np.array([rng.uniform(a["population_stroke_p05_m"], a["population_stroke_p95_m"]) for a in acts])
    rest_sw = float(robot["skin"]["rest_measurements"]["shoulder_width"])
    sw = shoulder_width(mesh)
    a = len(strokes)
    q = np.r_[strokes, np.full(model.n_joints - a, 0.5 * (sw - rest_sw))]
    q = model.clip(q)
    x = model.predict(q, np.zeros(len(model.bar_names))) if model.predict else model.linear(q)
    t = target_from_mesh(x, model.faces, "stand-in target")
    return t, (
        f"stand-in target: the predictor's {model.name} skin at strokes drawn from the design's population "
        f"range and platforms {q[a] * 1e3:.1f} mm from the {sex} body's shoulder width {sw * 1e3:.0f} mm "
        f"(the predictor has no shoulder-skin scene yet)"
    )


# ----------------------------------------------------------------------------- graph path


def _graph_demo(out: Path, args, log: DemoLog, t0: float) -> int | None:
    """A trial on the mock graph; None when the graph cannot run (fall back to offline)."""
    from mannequin.cli.graph import fresh_domain, start_graph

    budget = float(args.budget)
    os.environ["ROS_DOMAIN_ID"] = fresh_domain()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    t = time.monotonic()
    predictor, commander, how = _scene_choice(log)
    log.add("scene", "ran", how, time.monotonic() - t)
    t = time.monotonic()
    # the mock scanner sees the perturbed robot (config/mock_hardware.yaml) at DEMO_ROBOT_FIDELITY: the
    # closed loop scans up to DEMO_ROUNDS times, and each scan predicts the robot's skin
    mock = {"simulated_robot.fidelity": DEMO_ROBOT_FIDELITY}
    graph, nodes, why = start_graph(out, log.say, budget * 0.5, commander=commander, predictor=predictor, mock=mock)
    if graph is None:
        log.add("graph", "failed", f"{why}; see {out / 'graph.log'}", time.monotonic() - t)
        return None
    log.add(
        "graph",
        "ran",
        f"mannequin_launch --mock: {', '.join(nodes)} (ROS_DOMAIN_ID "
        f"{os.environ['ROS_DOMAIN_ID']}, log {out / 'graph.log'})",
        time.monotonic() - t,
    )
    os.environ["MANNEQUIN_CONFIG_DIR"] = str(out / "config")  # in-process model = the graph's config
    try:
        return _trial(out, args, log, t0, graph, nodes)
    finally:
        rc = graph.stop()
        log.add("graph_down", "ran", f"graph stopped (launcher exit {rc})")


def _scene_choice(log: DemoLog):
    """(predictor overrides, commander overrides, description): the shoulder skin when it
    builds here, else the configured scene."""
    from mannequin.planning import robot_model

    try:
        m = robot_model({"scene": "skin"}, fidelity="laplacian")
    except Exception as exc:  # noqa: BLE001 - fall back to the configured scene, and say so
        return (
            {},
            {"planner.bar_candidates": ["vented"], "loop.max_rounds": DEMO_ROUNDS},
            f"shoulder-skin scene unavailable ({type(exc).__name__}: {exc}): using the configured scene",
        )
    return (
        {"scene": "skin"},
        # one uniform bar configuration, refined on the Laplacian response, then brought onto the
        # shell (planner.shell_steps, the per-bar search on the shell: ~2-3 min on the skin),
        # checked by the predictor at DEMO_ROBOT_FIDELITY: the trial stays within the demo's budget
        {
            "planner.bar_candidates": ["vented"],
            "planner.refine_fidelity": "laplacian",
            "planner.align_rounds": 1,
            "predict.fidelity": DEMO_ROBOT_FIDELITY,
            "predict_timeout_s": 600.0,
            "scan_timeout_s": 600.0,
            "loop.max_rounds": DEMO_ROUNDS,
        },
        f"predictor on the shoulder skin ({m.name}, {m.n_vertices} vertices); plans on the Laplacian "
        f"response, then on the shell with its bars, checked by the predictor at {DEMO_ROBOT_FIDELITY}; the mock "
        f"scanner sees a perturbed robot at {DEMO_ROBOT_FIDELITY}",
    )


def _trial(out: Path, args, log: DemoLog, t0: float, graph, nodes) -> int:
    from mannequin.cli.output import print_imitation
    from mannequin.client import GraphUnavailable, Mannequin
    from mannequin.planning import robot_model

    budget = float(args.budget)
    with Mannequin(node_name="mannequin_demo", timeout_s=20.0) as robot:
        t = time.monotonic()
        try:
            needed = ["/plan", "/imitate", "/estop"]
            needed += ["/scan/evaluate"] if "scan_evaluator" in nodes else []
            needed += ["/recorder/start", "/recorder/stop"] if "trial_recorder" in nodes else []
            robot.wait_until_ready(needed, timeout_s=60.0)
        except GraphUnavailable as exc:
            log.add("connect", "failed", str(exc), time.monotonic() - t)
            return 3
        present = robot.status(listen_s=0.5).available
        from mannequin.config import node_parameters

        fid = node_parameters("shape_commander.yaml", "shape_commander").get("planner.refine_fidelity", "laplacian")
        model = robot_model(fidelity=fid)  # the commander's model (same private config)
        target, how = demo_target(model, args.seed, log)
        target_path = out / "target.ply"
        import trimesh

        trimesh.Trimesh(target.vertices, target.faces, process=False).export(target_path)
        log.add("target", "ran", f"{how} -> {target_path}", time.monotonic() - t)
        record = "trial_recorder" in nodes
        scan_on_graph = present.get("/scanner/capture", False)
        t = time.monotonic()

        def progress(fb):
            print(
                f"  [{fb.stage_index}/{fb.stage_count}] {fb.stage:<9s} {fb.progress * 100:5.1f}% {fb.detail}",
                file=sys.stderr,
                flush=True,
            )

        remaining = max(20.0, budget - (time.monotonic() - t0) - 40.0)
        handle = robot.imitate(
            str(target_path), record=record, skip_scan=not scan_on_graph, wait=False, feedback_callback=progress
        )
        if not hasattr(handle, "result"):
            log.add("imitate", "failed", handle.message, time.monotonic() - t)
            return 1
        try:
            result = handle.result(remaining)
        except GraphUnavailable:
            handle.cancel()
            log.add("imitate", "failed", "no result within the demo budget; canceled", time.monotonic() - t)
            return 1
        log.add(
            "imitate",
            "ran" if result.success else "failed",
            result.message + ("" if record else " (trial_recorder not running: not recorded)"),
            time.monotonic() - t,
        )
        if not result.success:
            print_imitation(result)
            return 1
        if not scan_on_graph:
            _scan_measured_robot(out, robot, model, target, target_path, result, log, present)
        print()
        print_imitation(result)
        (out / "result.json").write_text(json.dumps(jsonable(result), indent=2))
        maps = sorted((out / "trials").glob("*/heatmap.png"), key=lambda p: p.stat().st_mtime)
        if scan_on_graph and maps:  # this trial's heat map (the newest), written by the commander
            import shutil

            shutil.copy(maps[-1], out / "heatmap.png")
        _plot_regions(out / "regions.png", result.planned_regions, result.achieved_regions)
        if result.rounds:
            _plot_rounds(out / "rounds.png", result)
        log.add(
            "plots",
            "ran",
            f"{out / 'regions.png'}"
            + (f", {out / 'heatmap.png'}" if (out / "heatmap.png").exists() else "")
            + (f", {out / 'rounds.png'}" if result.rounds else ""),
        )
        if result.bag_path:
            _bag_report(result.bag_path, log)
        return 0


def _scan_measured_robot(out, robot, model, target, target_path, result, log: DemoLog, present) -> None:
    """No scanner on the graph: scan the predicted skin at the *measured* joint positions."""
    from mannequin.client import RegionErrorResult
    from mannequin.simulation.scanner import ScannerConfig, simulate_scan

    t = time.monotonic()
    st = robot.status(listen_s=0.5)
    missing = [n for n in model.joint_names if n not in st.joint_positions]
    if missing:
        log.add("scan", "failed", f"no measured position for {missing[:3]}...", time.monotonic() - t)
        return
    q = model.clip([st.joint_positions[n] for n in model.joint_names])
    x = model.predict(q, np.asarray(result.bar_pressure_pa)) if model.predict else model.linear(q)
    scan = simulate_scan(x, model.faces, ScannerConfig(spacing_m=0.002, seed=0))
    import trimesh

    scan_path = out / "scan.ply"
    trimesh.PointCloud(scan.points).export(scan_path)
    log.add(
        "scan",
        "ran",
        f"no /scanner/capture on the graph: simulated scan ({len(scan.points)} points, random "
        f"pose) of the predicted skin at the measured joint positions (max |measured - "
        f"planned| {np.max(np.abs(q - np.asarray(result.joint_positions))) * 1e3:.2f} mm)",
        time.monotonic() - t,
    )
    t = time.monotonic()
    heat = out / "heatmap.png"
    if present.get("/scan/evaluate", False):
        ev = robot.evaluate(scan_path, target_path, heatmap_path="demo_heatmap.png")  # in the evaluator's results_dir
        if not ev.success:
            log.add("evaluate", "failed", ev.message, time.monotonic() - t)
            return
        if ev.heatmap_path:
            import shutil

            shutil.copy(ev.heatmap_path, heat)
        result.achieved_mean_m, result.achieved_p95_m = ev.mean_m, ev.p95_m
        result.achieved_max_m, result.achieved_hausdorff_m = ev.scan_to_target_max_m, ev.hausdorff_m
        result.achieved_regions = ev.regions
        where = "/scan/evaluate"
    else:
        from mannequin.registration import evaluate

        ev = evaluate(scan.points, target.vertices, target.faces, heatmap_path=str(heat))
        m = ev.metrics
        result.achieved_mean_m, result.achieved_p95_m = m.scan_to_target.mean_m, m.scan_to_target.p95_m
        result.achieved_max_m, result.achieved_hausdorff_m = m.scan_to_target.max_m, m.hausdorff_m
        result.achieved_regions = [
            RegionErrorResult(k, s.count, s.mean_m, s.rms_m, s.p95_m, s.max_m) for k, s in m.regions.items()
        ]
        where = "in-process registration (no /scan/evaluate on the graph)"
    result.stage_names += ["scan(demo)", "evaluate(demo)"]
    result.stage_times_s += [0.0, time.monotonic() - t]
    log.add(
        "evaluate",
        "ran",
        f"{where}: achieved mean {result.achieved_mean_m * 1e3:.2f} mm, p95 "
        f"{result.achieved_p95_m * 1e3:.2f} mm, max {result.achieved_max_m * 1e3:.2f} mm",
        time.monotonic() - t,
    )


def _bag_report(bag_path: str, log: DemoLog) -> None:
    try:
        from mannequin.recording.bag import bag_message_counts

        counts = {k: v for k, v in bag_message_counts(bag_path).items() if v}
        log.add("bag", "ran", f"{bag_path}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    except Exception as exc:  # noqa: BLE001 - a report, not a step of the trial
        log.add("bag", "failed", f"{bag_path}: cannot read: {exc}")


# ----------------------------------------------------------------------------- offline path


def _offline_demo(out: Path, args, log: DemoLog) -> int:
    """The pipeline in-process on the ROS-free cores: model -> target -> plan -> scan -> evaluate."""
    from mannequin.client import RegionErrorResult
    from mannequin.planning import plan, robot_model

    t = time.monotonic()
    try:
        model = robot_model(fidelity="laplacian")
    except Exception as exc:  # noqa: BLE001
        log.add("model", "failed", f"robot model: {type(exc).__name__}: {exc}", time.monotonic() - t)
        return 1
    log.add(
        "model", "ran", f"{model.name}: {model.n_vertices} skin vertices, {model.n_joints} joints", time.monotonic() - t
    )
    t = time.monotonic()
    target, how = demo_target(model, args.seed, log)
    log.add("target", "ran", how, time.monotonic() - t)
    t = time.monotonic()
    try:
        p = plan(model, target, "lsq")
    except ValueError as exc:
        log.add("plan", "failed", str(exc), time.monotonic() - t)
        return 1
    log.add(
        "plan",
        "ran",
        f"{p.message}: predicted mean {p.predicted.mean_m * 1e3:.2f} mm, p95 "
        f"{p.predicted.p95_m * 1e3:.2f} mm, max {p.predicted.max_m * 1e3:.2f} mm",
        time.monotonic() - t,
    )
    (out / "plan.json").write_text(json.dumps(jsonable(p.to_dict()), indent=2))
    from mannequin.registration import evaluate
    from mannequin.simulation.scanner import ScannerConfig, simulate_scan

    t = time.monotonic()
    scan = simulate_scan(p.skin_vertices_m, p.skin_faces, ScannerConfig(spacing_m=0.002, seed=args.seed))
    ev = evaluate(scan.points, target.vertices, target.faces, heatmap_path=str(out / "heatmap.png"))
    m = ev.metrics.scan_to_target
    log.add(
        "scan+eval",
        "ran",
        f"simulated scan of the predicted skin (no hardware): mean {m.mean_m * 1e3:.2f} mm, "
        f"p95 {m.p95_m * 1e3:.2f} mm, max {m.max_m * 1e3:.2f} mm",
        time.monotonic() - t,
    )
    planned = [RegionErrorResult("all", s.count, s.mean_m, s.rms_m, s.p95_m, s.max_m) for s in [p.predicted.stats]]
    planned += [
        RegionErrorResult(k, s.count, s.mean_m, s.rms_m, s.p95_m, s.max_m) for k, s in p.predicted.regions.items()
    ]
    achieved = [
        RegionErrorResult(k, s.count, s.mean_m, s.rms_m, s.p95_m, s.max_m) for k, s in ev.metrics.regions.items()
    ]
    _plot_regions(out / "regions.png", planned, achieved)
    log.add("record", "skipped", "offline: no graph, nothing recorded")
    return 0


def _plot_rounds(path: Path, result) -> None:
    """Achieved p95 / mean per scan round [mm] (round 1: open loop), the planned p95 and the kept round."""
    plt = pyplot()

    k = [r.round for r in result.rounds]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(k, [r.achieved_p95_m * 1e3 for r in result.rounds], "o-", label="achieved p95")
    ax.plot(k, [r.achieved_mean_m * 1e3 for r in result.rounds], "s--", label="achieved mean")
    if math.isfinite(result.planned_p95_m):
        ax.axhline(result.planned_p95_m * 1e3, color="grey", lw=1, ls=":", label="planned p95")
    if math.isfinite(result.planned_scan_p95_m):
        ax.axhline(result.planned_scan_p95_m * 1e3, color="black", lw=1, ls="--", label="planned p95, as a scan")
    best = [r for r in result.rounds if r.round == result.best_round]
    if best:
        ax.plot([best[0].round], [best[0].achieved_p95_m * 1e3], "r*", ms=14, label="kept")
    ax.set_xticks(k, ["1 (open loop)"] + [str(i) for i in k[1:]])
    ax.set_xlabel("scan round")
    ax.set_ylabel("error [mm]")
    ax.set_title("closed loop: scan -> target error per round")
    ax.legend(fontsize=8)
    save(fig, path, dpi=120)


def _plot_regions(path: Path, planned, achieved) -> None:
    """Bar chart of the p95 / max error per region [mm], planned next to achieved."""
    plt = pyplot()

    names = list(dict.fromkeys([r.region for r in planned] + [r.region for r in achieved]))
    fig, ax = plt.subplots(figsize=(7, 3.5))
    x = np.arange(len(names))
    width = 0.2
    for k, (label, regions) in enumerate((("planned", planned), ("achieved", achieved))):
        by = {r.region: r for r in regions}
        if not by:
            continue
        ax.bar(
            x + (2 * k - 1) * width,
            [by[n].p95_m * 1e3 if n in by else math.nan for n in names],
            width,
            label=f"{label} p95",
        )
        ax.bar(
            x + 2 * k * width,
            [by[n].max_m * 1e3 if n in by else math.nan for n in names],
            width,
            label=f"{label} max",
            alpha=0.6,
        )
    ax.set_xticks(x, names)
    ax.set_ylabel("error [mm]")
    ax.set_title("shape error per region")
    ax.legend(fontsize=8)
    save(fig, path, dpi=120)
