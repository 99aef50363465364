"""Scan evaluation benchmark: speed and accuracy against scan size, and success rate
over random initial poses for plain open3d ICP versus ours, in one run.

Target: the synthetic asymmetric shoulder (``shoulder_like_mesh(58)``, 19 496 vertices,
0.34 m^2). Scans come from the simulated scanner (0.1 mm noise, visibility from 8
viewpoints, 4 holes) at 0.5 mm spacing (about 1M visible points), randomly thinned to
each size. A trial succeeds when the recovered scan -> target transform is within
0.1 deg and 0.1 mm (at the target's centroid) of the truth.

* size sweep (10k .. 1M points): wall time of ``evaluate`` (registration on voxels,
  metrics on every point), with the target prepared in the call ("cold") and reused
  ("warm", as the node does for a repeated target), and the pose error;
* success: ``--trials`` random poses (rotation uniform on SO(3), translation +-0.5 m)
  of 200k-point scans, full and 50 % partial (one side of a random plane cut away),
  for ``plain_icp`` (open3d point-to-plane from identity), the same with the
  centroids aligned first (so only the rotation is left to ICP), and ``register``.

Writes results/bench/registration_size.csv, registration_success.csv,
registration.png and registration_heatmap.png. The goal of issue 6: 200k points
against a 20k-vertex target aligned and measured in <= 1 s on 2 cores, success >= 99 %.
The machine is shared: the load average at start is printed and written with the data.
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from pathlib import Path

import numpy as np

from mannequin.plotting import pyplot, save
from mannequin.registration import (
    evaluate,
    plain_icp,
    pose_error,
    prepare_target,
    register,
    rigid_transform,
    transform_points,
)
from mannequin.registration.synthetic import shoulder_like_mesh
from mannequin.simulation.scanner import ScannerConfig, random_pose, simulate_scan

METHODS = ("plain_icp", "plain_icp_centred", "ours")
SIZES = (10_000, 50_000, 100_000, 200_000, 500_000, 1_000_000)
ANGLE_TOL_RAD = np.radians(0.1)
TRANS_TOL_M = 1e-4


def _ok(angle, trans):
    return bool(angle < ANGLE_TOL_RAD and trans < TRANS_TOL_M)


def _thin(points, n, rng):
    return points if len(points) <= n else points[rng.choice(len(points), n, replace=False)]


def _half(points, rng):
    d = rng.normal(size=3)
    s = (points - points.mean(axis=0)) @ (d / np.linalg.norm(d))
    return points[s <= np.median(s)]


def size_sweep(v, f, region, dense, repeats, rng):
    target = prepare_target(v, f)
    centre = v.mean(axis=0)
    rows = []
    for n in SIZES:
        if n > len(dense):
            print(f"  skip {n}: the dense scan has only {len(dense)} points")
            continue
        for rep in range(repeats):
            pose = random_pose(rng, 0.5)
            pts = transform_points(pose, _thin(dense, n, rng))
            truth = np.linalg.inv(pose)
            t = time.perf_counter()
            cold = evaluate(pts, v, f, region)
            t_cold = time.perf_counter() - t
            t, c = time.perf_counter(), time.process_time()
            warm = evaluate(pts, target=target, target_region=region)
            t_warm, c_warm = time.perf_counter() - t, time.process_time() - c
            a, tr = pose_error(warm.transform, truth, centre)
            rows.append(
                dict(
                    points=n,
                    repeat=rep,
                    cold_s=t_cold,
                    warm_s=t_warm,
                    warm_cpu_s=c_warm,
                    prepare_target_s=cold.timings["prepare_target"],
                    register_s=warm.timings["register"],
                    metrics_s=warm.timings["metrics"],
                    angle_deg=np.degrees(a),
                    translation_mm=tr * 1e3,
                    success=_ok(a, tr),
                    p95_mm=warm.metrics.scan_to_target.p95_m * 1e3,
                    fitness=warm.registration.fitness,
                    trusted=warm.registration.trusted,
                )
            )
            r = rows[-1]
            print(
                f"  {n:>8d} pts  cold {t_cold:.3f} s  warm {t_warm:.3f} s (cpu {c_warm:.3f} s)"
                f" (register {r['register_s']:.3f}, metrics {r['metrics_s']:.3f})"
                f"  err {r['angle_deg']:.4f} deg {r['translation_mm']:.4f} mm",
                flush=True,
            )
    return rows


def success_trials(v, f, bases, trials, n_points, rng):
    target = prepare_target(v, f)
    centre = v.mean(axis=0)
    rows = []
    for k in range(trials):
        for partial in (False, True):
            base = bases[k % len(bases)]
            pts = _thin(_half(base, rng) if partial else base, n_points, rng)
            pose = random_pose(rng, 0.5)
            pts = transform_points(pose, pts)
            truth = np.linalg.inv(pose)
            for method in METHODS:
                t = time.perf_counter()
                if method == "ours":
                    res = register(pts, target=target)
                elif method == "plain_icp_centred":
                    # Translation solved by centroids: what is left for ICP is the rotation.
                    init = rigid_transform(np.eye(3), v.mean(axis=0) - pts.mean(axis=0))
                    res = plain_icp(pts, v, f, target=target, init=init)
                else:
                    res = plain_icp(pts, v, f, target=target)
                dt = time.perf_counter() - t
                a, tr = pose_error(res.transform, truth, centre)
                rows.append(
                    dict(
                        trial=k,
                        partial=partial,
                        method=method,
                        points=len(pts),
                        initial_angle_deg=np.degrees(pose_error(pose, np.eye(4))[0]),
                        angle_deg=np.degrees(a),
                        translation_mm=tr * 1e3,
                        success=_ok(a, tr),
                        trusted=res.trusted,
                        fitness=res.fitness,
                        time_s=dt,
                    )
                )
        if (k + 1) % 10 == 0:
            print(f"  {k + 1}/{trials} poses", flush=True)
    return rows


def _write_csv(path, rows, comment):
    with open(path, "w", newline="") as fh:
        fh.write(f"# {comment}\n")
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _plot(path, size_rows, succ_rows):
    plt = pyplot()

    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4.2))
    sizes = sorted({r["points"] for r in size_rows})
    for key, label in (
        ("cold_s", "evaluate, target prepared in the call"),
        ("warm_s", "evaluate, prepared target"),
        ("register_s", "registration only"),
        ("metrics_s", "metrics only"),
    ):
        med = [np.median([r[key] for r in size_rows if r["points"] == n]) for n in sizes]
        ax1.plot(sizes, med, "o-", label=label)
    ax1.axhline(1.0, color="k", ls="--", lw=0.8, label="goal 1 s")
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel("scan points")
    ax1.set_ylabel("median wall time [s]")
    ax1.legend(fontsize=7)
    ax1.set_title("time vs scan size (2 shared cores)")
    for key, label in (("angle_deg", "rotation error [deg]"), ("translation_mm", "translation error [mm]")):
        ax2.plot(sizes, [max(r[key] for r in size_rows if r["points"] == n) for n in sizes], "o-", label=label)
    ax2.axhline(0.1, color="k", ls="--", lw=0.8, label="tolerance 0.1")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("scan points")
    ax2.set_title("worst pose error vs scan size")
    ax2.legend(fontsize=7)
    labels, rates = [], []
    for partial in (False, True):
        for method in METHODS:
            sel = [r["success"] for r in succ_rows if r["partial"] == partial and r["method"] == method]
            labels.append(f"{method.replace('plain_icp_', 'plain ')}\n{'50% partial' if partial else 'full'}")
            rates.append(100.0 * np.mean(sel))
    bars = ax3.bar(labels, rates, color=["tab:gray", "tab:olive", "tab:blue"] * 2)
    for b, r in zip(bars, rates):
        ax3.text(b.get_x() + b.get_width() / 2, r + 1, f"{r:.0f}%", ha="center")
    ax3.axhline(99, color="k", ls="--", lw=0.8)
    ax3.set_ylim(0, 110)
    ax3.set_ylabel("success [%] (0.1 deg, 0.1 mm)")
    ax3.set_title(f"random SO(3) poses, {len(succ_rows) // (2 * len(METHODS))} trials each")
    ax3.tick_params(axis="x", labelsize=7)
    save(fig, path, dpi=100)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench_registration")
    ap.add_argument("--out", default="results/bench")
    ap.add_argument("--trials", type=int, default=int(os.environ.get("BENCH_REGISTRATION_TRIALS", 100)))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    note = f"cpus={os.cpu_count()} loadavg_at_start={load[0]:.2f},{load[1]:.2f},{load[2]:.2f}"
    print(f"registration benchmark ({note})")
    rng = np.random.default_rng(args.seed)
    v, f, region = shoulder_like_mesh(58)
    t = time.perf_counter()
    dense = simulate_scan(v, f, ScannerConfig(spacing_m=0.0005, seed=args.seed), random_pose_on=False)
    print(f"target {len(v)} vertices; dense scan {len(dense.points)} points in {time.perf_counter() - t:.1f} s")

    print("size sweep:")
    size_rows = size_sweep(v, f, region, dense.points, args.repeats, rng)
    _write_csv(out / "registration_size.csv", size_rows, note)

    print(f"success over {args.trials} random poses (200k points, full and 50% partial):")
    bases = [
        _thin(
            simulate_scan(v, f, ScannerConfig(spacing_m=0.00085, seed=100 + k), random_pose_on=False).points,
            200_000,
            rng,
        )
        for k in range(5)
    ]
    succ_rows = success_trials(v, f, bases, args.trials, 200_000, rng)
    _write_csv(out / "registration_success.csv", succ_rows, note)
    _plot(out / "registration.png", size_rows, succ_rows)

    ev = evaluate(
        transform_points(random_pose(rng, 0.5), bases[0]),
        v * 1.01,
        f,
        region,
        heatmap_path=str(out / "registration_heatmap.png"),
    )
    print(f"heat map (target scaled 1 %): p95 {ev.metrics.scan_to_target.p95_m * 1e3:.2f} mm -> {ev.heatmap_path}")

    print("\nsummary")
    for n in sorted({r["points"] for r in size_rows}):
        sel = [r for r in size_rows if r["points"] == n]
        print(
            f"  {n:>8d} pts: warm median {np.median([r['warm_s'] for r in sel]):.3f} s"
            f" (cpu {np.median([r['warm_cpu_s'] for r in sel]):.3f} s),"
            f" cold median {np.median([r['cold_s'] for r in sel]):.3f} s,"
            f" worst err {max(r['angle_deg'] for r in sel):.4f} deg / {max(r['translation_mm'] for r in sel):.4f} mm"
        )
    for partial in (False, True):
        for method in METHODS:
            sel = [r for r in succ_rows if r["partial"] == partial and r["method"] == method]
            succ = np.mean([r["success"] for r in sel])
            false_trust = np.mean([r["trusted"] and not r["success"] for r in sel])
            print(
                f"  {method:17s} {'partial' if partial else 'full   '}: success {100 * succ:5.1f} %"
                f"  trusted-but-wrong {100 * false_trust:4.1f} %  median {np.median([r['time_s'] for r in sel]):.3f} s"
            )
    print(f"outputs in {out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
