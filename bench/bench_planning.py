"""Planner benchmark: bounded least squares (ours) against the paper's per-patch rule (eq. 11)
on the same bodies, plus the achieved error of a simulated trial.

Bodies: population bodies (``geometry.body.sample_population``, alternating sexes) on the
predictor's shoulder-skin scene, plans refined and judged with ``--fidelity`` (fem_pass).
Where the shoulder-skin scene cannot be built, a "body" is the stand-in skin
shaped by the predictor at strokes drawn from the design's population stroke range and
platforms from a population body's shoulder width (``mannequin.cli.demo.demo_target``), in
three kinds:

* ``reachable``  exactly that shape (the exact answer exists inside the limits);
* ``detail``     plus smooth bumps along the normals (amplitude 3 mm, 40 mm wavelength):
                 shape detail no command reproduces exactly;
* ``beyond``     strokes 1.5x the population p95 (some beyond 20 mm): the limits bind.

Per body and method: predicted mean / p95 / max skin -> target error, planning time; for the
lsq plan also the achieved error of a simulated trial (joint positions with the emulator's
20 um potentiometer noise -> the mock hardware's perturbed simulated robot at reference
fidelity -> simulated scan, random pose -> registration -> scan -> target error). Writes results/bench/planning.csv
and planning.png.

Section ``jamming`` (``--section jamming``; ``all``, the default, runs both): per-bar jamming
against all vented on ``--bodies`` population bodies (20 by default in this section) with the
predictor at ``--fidelity`` (fem_pass by default in this section: the shell model, where jammed
bars change the skin). One lsq plan per body with ``bar_search`` greedy: its search starts from
the (polished, ``--polish-steps``) all-vented plan and jams bars (mirror pairs) while the
predicted p95 drops by more than ``--min-gain-mm``, within ``--budget`` predictions, over the
``--patches`` worst patches a round. All vented = the lower of the search's start and that
plan's joints re-solved once without a bar, so a gain is what the bars bought. Writes
results/bench/planning_jamming.csv (body, p95_vented_mm, p95_per_bar_mm, bars_jammed, time_s,
then the bars, each kept step's gain, predictions, the search's stop reason; a body whose plan
failed has NaNs and the reason) and planning_jamming.png, and prints on how many bodies the
per-bar plan predicts lower and the median gain. A prediction of the shoulder skin's shell
costs seconds, so a body costs up to ``--budget`` + 3 of them (~4 min a body on the 2-core
machine at fem_pass): mind the time at 20 bodies.

Each body is one task of ``mannequin.sweep.run_per_body``: ``--workers N`` local worker
processes (default one per core; 1: in this process), ``--scheduler tcp://HOST:8786`` an
existing Dask cluster. Every worker builds the robot model (and the simulated robot) once,
for all its bodies; a body's simulated-trial noise is seeded by (``--seed``, body), so its
numbers do not depend on which worker ran it. A body whose planning raised is a row with the
reason (``method`` "failed" in planning.csv, ``stop`` in planning_jamming.csv) and is
counted in the summary; the others are compared.
"""

from __future__ import annotations

import argparse
import csv
import functools
import math
import sys
import time
from pathlib import Path

import numpy as np

from mannequin.plotting import pyplot, save


def _population(model, n, seed):
    """n population bodies (alternating sexes) as targets: the real thing, on the shoulder skin."""
    from mannequin.cli.demo import population_body
    from mannequin.planning import target_from_mesh

    out = []
    for i in range(n):
        sex, params, mesh = population_body(seed + i)
        out.append((sex, target_from_mesh(mesh.vertices, mesh.faces, f"population {seed + i} {sex}", params)))
    return out


def _bodies(model, n, seed):
    from mannequin.cli.demo import DemoLog, demo_target
    from mannequin.geometry.skin import vertex_normals
    from mannequin.planning import target_from_mesh

    quiet = DemoLog()
    quiet.say = lambda s: None
    out = []
    for i in range(n):
        kind = ("reachable", "detail", "beyond")[i % 3]
        t, _ = demo_target(model, seed + i, quiet)
        if kind == "detail":
            v = t.vertices
            nrm = vertex_normals(v, t.faces)
            k = 2 * np.pi / 0.04
            bump = 0.003 * np.sin(k * v[:, 0] + i) * np.cos(k * v[:, 1]) * np.sin(k * v[:, 2] + 0.5 * i)
            t = target_from_mesh(v + bump[:, None] * nrm, t.faces, "detail")
        elif kind == "beyond":
            from mannequin.config import load_yaml

            acts = load_yaml("robot.yaml")["actuators"]
            q = np.r_[[1.5 * a["population_stroke_p95_m"] for a in acts], np.full(model.n_joints - len(acts), 0.03)]
            x = model.linear(q)  # the predictor refuses joints past the limits: its linear response extrapolates
            t = target_from_mesh(x, model.faces, "beyond")
        out.append((kind, t))
    return out


def _achieved(model, plan, target, rng, robot=None):
    """Achieved error of a simulated trial. ``robot``: the mock hardware's perturbed simulated
    robot (simulation.robot.SimulatedSkin); None = the planner's own model."""
    from mannequin.registration import evaluate
    from mannequin.simulation.scanner import ScannerConfig, simulate_scan

    q = model.clip(plan.joint_positions_m + rng.normal(0.0, 20e-6, model.n_joints))
    if robot is None:
        x, faces = model.predict(q, plan.bar_pressure_pa), model.faces
    else:
        x, faces, _ = robot.skin(dict(zip(plan.joint_names, q)), dict(zip(plan.bar_names, plan.bar_pressure_pa)))
    t0 = time.perf_counter()
    scan = simulate_scan(x, faces, ScannerConfig(spacing_m=0.003, seed=int(rng.integers(1 << 30))))
    ev = evaluate(scan.points, target.vertices, target.faces)
    m = ev.metrics.scan_to_target
    return m.mean_m, m.p95_m, m.max_m, ev.metrics.hausdorff_m, time.perf_counter() - t0


SECTION_DEFAULTS = {
    "methods": {"bodies": 12, "fidelity": "laplacian"},
    "jamming": {"bodies": 20, "fidelity": "fem_pass"},
}


def main(argv=None) -> int:
    from mannequin.sweep import add_sweep_arguments

    ap = argparse.ArgumentParser(prog="bench_planning")
    ap.add_argument("--out", default="results/bench")
    ap.add_argument(
        "--section",
        choices=("all", "methods", "jamming"),
        default="all",
        help="methods: lsq vs per-patch (planning.csv); jamming: per-bar jamming vs all vented "
        "(planning_jamming.csv); all: both",
    )
    ap.add_argument(
        "--bodies", type=int, default=None, help="population bodies (default: 12 for methods, 20 for jamming)"
    )
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--no-achieved", action="store_true", help="skip the simulated scan + registration")
    ap.add_argument(
        "--fidelity",
        default=None,
        help="predictor level refining and judging the plans (default: laplacian for methods, "
        "fem_pass for jamming): laplacian (milliseconds, blind to jamming), fem_pass, coupled",
    )
    ap.add_argument("--bars", default="vented,jammed", help="bar configurations the lsq plan tries (methods)")
    ap.add_argument(
        "--budget",
        type=int,
        default=None,
        help="jamming: predictions the per-bar search may use (default LsqOptions.bar_search_budget)",
    )
    ap.add_argument(
        "--patches",
        type=int,
        default=None,
        help="jamming: worst patches whose bars a round tries (default LsqOptions.bar_search_patches)",
    )
    ap.add_argument(
        "--min-gain-mm",
        type=float,
        default=None,
        help="jamming: p95 drop a kept bar must buy [mm] (default LsqOptions.bar_search_min_gain_m)",
    )
    ap.add_argument(
        "--polish-steps",
        type=int,
        default=0,
        help="jamming: polish steps of the all-vented plan and, if bars were jammed, of the result "
        "(each ~25 predictions)",
    )
    add_sweep_arguments(ap)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rc = 0
    for section in ("methods", "jamming") if args.section == "all" else (args.section,):
        d = SECTION_DEFAULTS[section]
        bodies = d["bodies"] if args.bodies is None else args.bodies
        fidelity = args.fidelity or d["fidelity"]
        print(f"=== planning: {section} ({bodies} bodies, {fidelity}) ===", flush=True)
        rc |= (_methods if section == "methods" else _jamming)(args, out, bodies, fidelity)
    return rc


@functools.lru_cache(maxsize=1)
def _simulated_robot():
    """The robot the mock scanner sees (perturbed, reference fidelity), built once per process."""
    from mannequin.config import node_parameters
    from mannequin.simulation.robot import SimulatedSkin

    params = {**node_parameters("deformation_predictor.yaml", "deformation_predictor"), "scene": "skin"}
    return SimulatedSkin(params, fidelity="reference")


def _methods_body(item, *, scene, fidelity, bars, achieved, seed) -> list[dict]:
    """The three methods' rows of one body ``item`` = (index, kind, target): predicted errors
    [mm], planning time [s], and for lsq the achieved error of a simulated trial (noise and
    scan seeded by (seed, index), so a body's numbers do not depend on where it ran)."""
    from mannequin.planning import LsqOptions, cached_robot_model, plan_lsq, plan_per_patch

    i, kind, target = item
    model = cached_robot_model(scene, fidelity)
    rng = np.random.default_rng([seed, i])
    rows = []
    for method in ("lsq", "lsq_linear", "per_patch"):
        t = time.perf_counter()
        if method == "per_patch":
            p = plan_per_patch(model, target)
        elif method == "lsq":
            p = plan_lsq(
                model, target, LsqOptions(bar_candidates=tuple(bars.split(",")), refine_iterations=1, align_rounds=2)
            )
        else:  # the linear response alone, no predictor refine, no per-patch seed
            p = plan_lsq(
                model,
                target,
                LsqOptions(bar_candidates=("vented",), refine_iterations=0, align_rounds=0, per_patch_candidate=False),
            )
        dt = time.perf_counter() - t
        row = {
            "body": i,
            "kind": kind,
            "method": method,
            "mean_mm": p.predicted.mean_m * 1e3,
            **{f"{k}_p95_mm": v.p95_m * 1e3 for k, v in p.predicted.regions.items()},
            "p95_mm": p.predicted.p95_m * 1e3,
            "max_mm": p.predicted.max_m * 1e3,
            "plan_s": dt,
            "predictions": p.predictions,
            "at_limit": int(
                np.sum((p.joint_positions_m <= model.lower_m + 1e-9) | (p.joint_positions_m >= model.upper_m - 1e-9))
            ),
        }
        if method == "lsq" and achieved:
            am, ap95, amax, haus, et = _achieved(model, p, target, rng, _simulated_robot() if scene else None)
            row.update(
                achieved_mean_mm=am * 1e3,
                achieved_p95_mm=ap95 * 1e3,
                achieved_max_mm=amax * 1e3,
                achieved_hausdorff_mm=haus * 1e3,
                evaluate_s=et,
            )
        rows.append(row)
    return rows


def _print_methods_rows(rows):
    for row in rows:
        print(
            f"body {row['body']:2d} {row['kind']:9s} {row['method']:10s} mean {row['mean_mm']:6.2f} "
            f"p95 {row['p95_mm']:6.2f} max {row['max_mm']:6.2f} mm  {row['plan_s']:5.1f} s"
            + (f"  achieved p95 {row['achieved_p95_mm']:.2f} mm" if "achieved_p95_mm" in row else ""),
            flush=True,
        )


def _methods(args, out: Path, n_bodies: int, fidelity: str) -> int:
    from mannequin.planning import cached_robot_model
    from mannequin.sweep import failure_summary, failures, run_per_body

    args.bodies, args.fidelity = n_bodies, fidelity
    t = time.perf_counter()
    scene = "skin"
    try:
        model = cached_robot_model(scene, args.fidelity)
        bodies = _population(model, args.bodies, args.seed)
    except RuntimeError as exc:
        print(f"shoulder-skin scene unavailable ({exc}): stand-in scene and stand-in bodies")
        scene, fidelity = None, "laplacian"
        model = cached_robot_model(scene, fidelity)
        bodies = _bodies(model, args.bodies, args.seed)
    print(
        f"model {model.name}: {model.n_vertices} skin vertices, refine {model.fidelity} "
        f"({time.perf_counter() - t:.1f} s)"
    )
    body = functools.partial(
        _methods_body, scene=scene, fidelity=fidelity, bars=args.bars, achieved=not args.no_achieved, seed=args.seed
    )
    results = run_per_body(
        body,
        [(i, kind, target) for i, (kind, target) in enumerate(bodies)],
        workers=args.workers,
        scheduler=args.scheduler,
        label="planning methods",
        on_result=lambda r: _print_methods_rows(r.value) if r.ok else None,
    )
    rows = [row for r in results if r.ok for row in r.value]
    failed = failures(results)
    for i, msg in failed:
        rows.append({"body": i, "kind": bodies[i][0], "method": "failed", "error": msg})
    if len(failed) == len(results):
        print(failure_summary(failed, len(results)))
        return 1
    rows.sort(key=lambda r: r["body"])
    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 99)
    with open(out / "planning.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, restval="")
        w.writeheader()
        w.writerows(rows)
    planned = [r.index for r in results if r.ok]
    by = {(r["body"], r["method"]): r for r in rows}
    wins = [by[(b, "lsq")]["p95_mm"] < by[(b, "per_patch")]["p95_mm"] for b in planned]
    ties = [by[(b, "lsq")]["p95_mm"] == by[(b, "per_patch")]["p95_mm"] for b in planned]
    print(
        f"\nlsq predicts a lower p95 than per_patch on {sum(wins)} of {len(wins)} bodies "
        f"({sum(ties)} ties: the per-patch seed was kept)"
    )
    if failed:
        print(failure_summary(failed, len(results)))
    kinds = sorted({r["kind"] for r in rows})
    for kind in kinds:
        for method in ("lsq", "lsq_linear", "per_patch"):
            sel = [r for r in rows if r["kind"] == kind and r["method"] == method]
            if sel:
                print(
                    f"{kind:9s} {method:10s} median p95 {np.median([r['p95_mm'] for r in sel]):6.2f} mm, "
                    f"median max {np.median([r['max_mm'] for r in sel]):6.2f} mm, "
                    f"median time {np.median([r['plan_s'] for r in sel]):5.2f} s"
                )
    _plot(out / "planning.png", rows, planned)
    print(f"outputs in {out}/")
    return 0 if all(w or t for w, t in zip(wins, ties)) else 1


def _jamming_body(item, *, fidelity, options) -> dict:
    """The CSV row of one body ``item`` = (index, sex, seed, target): its greedy per-bar plan
    against all vented (errors [mm], time [s], the bars and the search's steps); raises
    RuntimeError when no candidate reached an equilibrium of the predictor."""
    from mannequin.planning import cached_robot_model, plan_lsq

    i, sex, seed, target = item
    t = time.perf_counter()
    p = plan_lsq(cached_robot_model("skin", fidelity), target, options)
    dt = time.perf_counter() - t
    s = p.bar_search
    # all vented: the plan the search starts from, or its joints re-solved without a bar if lower
    vented = min(s.get("p95_start_m", p.predicted.p95_m), s.get("p95_start_resolved_m", np.inf))
    return {
        "body": i,
        "p95_vented_mm": vented * 1e3,
        "p95_per_bar_mm": p.predicted.p95_m * 1e3,
        "bars_jammed": len(p.bars_jammed),
        "time_s": dt,
        "sex": sex,
        "seed": seed,
        "gain_mm": (vented - p.predicted.p95_m) * 1e3,
        "bars": " ".join(p.bars_jammed),
        "bar_gains_mm": " ".join(f"{b['gain_m'] * 1e3:.3f}" for b in p.bar_steps),
        "predictions": p.predictions,
        "search_predictions": s.get("predictions", 0),
        "search_rounds": s.get("rounds", 0),
        "candidates_tried": len(s.get("tried", [])),
        "best_candidate_gain_mm": (vented - min((c["p95_m"] for c in s.get("tried", [])), default=vented)) * 1e3,
        "stop": s.get("stop", ""),
        "mean_per_bar_mm": p.predicted.mean_m * 1e3,
        "max_per_bar_mm": p.predicted.max_m * 1e3,
    }


def _jamming_row(r, item) -> dict:
    """The CSV row of a sweep result: the body's row, or NaNs and the reason its plan failed."""
    if r.ok:
        return r.value
    i, sex, seed, _ = item
    return {
        "body": i,
        "p95_vented_mm": math.nan,
        "p95_per_bar_mm": math.nan,
        "bars_jammed": 0,
        "time_s": r.time_s,
        "sex": sex,
        "seed": seed,
        "gain_mm": math.nan,
        "stop": f"plan failed: {r.error}",
    }


def _jamming(args, out: Path, n_bodies: int, fidelity: str) -> int:
    """Per-bar jamming against all vented on population bodies; 0 when it ran."""
    from dataclasses import replace

    from mannequin.planning import LsqOptions, cached_robot_model
    from mannequin.sweep import failure_summary, failures, run_per_body

    t = time.perf_counter()
    try:
        model = cached_robot_model("skin", fidelity)
    except RuntimeError as exc:
        print(f"shoulder-skin scene unavailable ({exc}): no jamming comparison")
        return 1
    print(
        f"model {model.name}: {model.n_vertices} skin vertices, {len(model.bar_names)} bars, {fidelity} "
        f"({time.perf_counter() - t:.1f} s)",
        flush=True,
    )
    o = LsqOptions(
        bar_candidates=("vented",),
        bar_search="greedy",
        refine_iterations=1,
        align_rounds=1,
        polish_steps=args.polish_steps,
    )
    if args.budget is not None:
        o = replace(o, bar_search_budget=args.budget)
    if args.patches is not None:
        o = replace(o, bar_search_patches=args.patches)
    if args.min_gain_mm is not None:
        o = replace(o, bar_search_min_gain_m=args.min_gain_mm * 1e-3)
    print(
        f"per-bar search: budget {o.bar_search_budget} predictions, {o.bar_search_patches} patches a round, "
        f"min gain {o.bar_search_min_gain_m * 1e3:.2f} mm, polish steps {o.polish_steps}",
        flush=True,
    )
    items = [(i, sex, args.seed + i, target) for i, (sex, target) in enumerate(_population(model, n_bodies, args.seed))]
    rows = []

    def arrived(r):  # print the body, rewrite the CSV: a long run keeps what it has
        row = _jamming_row(r, items[r.index])
        _print_jamming_row(row)
        rows.append(row)
        rows.sort(key=lambda x: x["body"])
        _write_csv(out / "planning_jamming.csv", rows)

    results = run_per_body(
        functools.partial(_jamming_body, fidelity=fidelity, options=o),
        items,
        workers=args.workers,
        scheduler=args.scheduler,
        label="planning jamming",
        on_result=arrived,
    )
    planned = [r.value for r in results if r.ok]
    failed = failures(results)
    if not planned:
        print("no body was planned" + (f": {failure_summary(failed, len(results))}" if failed else ""))
        return 1
    gains = np.array([r["gain_mm"] for r in planned])
    lower = int(np.sum(gains > 0))
    print(
        f"\nper-bar jamming predicts a lower p95 than all vented on {lower} of {len(planned)} bodies planned "
        f"({len(failed)} plans failed); "
        f"median gain {np.median(gains):.3f} mm (over the bodies it helped: "
        f"{np.median(gains[gains > 0]) if lower else 0.0:.3f} mm); bars jammed median "
        f"{np.median([r['bars_jammed'] for r in planned]):.0f}; median time "
        f"{np.median([r['time_s'] for r in planned]):.0f} s"
    )
    if failed:
        print(failure_summary(failed, len(results)))
    _plot_jamming(out / "planning_jamming.png", planned, fidelity)
    print(f"outputs in {out}/")
    return 0


def _print_jamming_row(r):
    if not np.isfinite(r["p95_vented_mm"]):
        print(f"body {r['body']:2d} {r['sex']:6s} {r['stop']}", flush=True)
        return
    print(
        f"body {r['body']:2d} {r['sex']:6s} p95 vented {r['p95_vented_mm']:6.2f} -> per-bar "
        f"{r['p95_per_bar_mm']:6.2f} mm ({r['bars_jammed']} bars: {r['bars'] or '-'}; {r['predictions']} "
        f"predictions, {r['time_s']:6.1f} s; {r['stop']})",
        flush=True,
    )


def _write_csv(path, rows):
    keys = list(max(rows, key=len))  # a failed body's row has the leading columns only
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, restval="")
        w.writeheader()
        w.writerows(rows)


def _plot_jamming(path, rows, fidelity):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.8))
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["p95_vented_mm"] for r in rows], 0.4, color="tab:gray", label="all vented")
    ax.bar(x + 0.2, [r["p95_per_bar_mm"] for r in rows], 0.4, color="tab:blue", label="per-bar jamming")
    for xi, r in zip(x, rows):
        ax.annotate(str(r["bars_jammed"]), (xi + 0.2, r["p95_per_bar_mm"]), ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, [str(r["body"]) for r in rows], fontsize=7)
    ax.set_xlabel("population body (number above a bar: bars jammed)")
    ax.set_ylabel("predicted p95 error [mm]")
    ax.set_title(f"planner: per-bar jamming vs all vented ({fidelity})")
    ax.legend(fontsize=8)
    save(fig, path, dpi=120)


def _plot(path, rows, bodies):
    """Predicted p95 per method of the planned ``bodies`` (indices), lsq's achieved p95 beside."""
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(9, 3.8))
    x = np.arange(len(bodies))
    for k, (method, color) in enumerate((("lsq", "tab:green"), ("lsq_linear", "tab:olive"), ("per_patch", "tab:gray"))):
        v = [next(r["p95_mm"] for r in rows if r["body"] == b and r["method"] == method) for b in bodies]
        ax.bar(x + (k - 1) * 0.27, v, 0.27, color=color, label=method)
    ach = [
        next((r.get("achieved_p95_mm") for r in rows if r["body"] == b and r["method"] == "lsq"), None) for b in bodies
    ]
    if all(a is not None for a in ach):
        ax.scatter(x - 0.27, ach, marker="x", color="k", zorder=3, label="lsq achieved (simulated scan)")
    kinds = [next(r["kind"] for r in rows if r["body"] == b) for b in bodies]
    ax.set_xticks(x, [f"{b}\n{k}" for b, k in zip(bodies, kinds)], fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("predicted p95 error [mm]")
    ax.set_title("planner: bounded least squares vs the paper's per-patch rule (eq. 11)")
    ax.legend(fontsize=8)
    save(fig, path, dpi=120)


if __name__ == "__main__":
    sys.exit(main())
