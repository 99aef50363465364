"""The predictor's calibration on the product's configuration (config/deformation_predictor.yaml):
each fidelity level's Hausdorff error to the reference level (max over the physics bench's skin
commands, bench_shell._skin_cases) and its median time per prediction, measured by
``Predictor.calibrate`` with warm starts off.

Writes results/bench/predictor_calibration.csv (level,command,hausdorff_to_reference_mm,time_s)
and .png (error against time), and the generated src/mannequin/data/predictor_calibration.yaml
the predictor and deformation_predictor take their ``expected_*`` values from.

    python -m bench.bench_calibration [--random-commands 2] [--no-write]
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from bench.bench_shell import _skin_cases
from mannequin.config import node_parameters
from mannequin.physics.predictor import (
    CALIBRATED,
    DEFAULTS,
    FIDELITIES,
    Predictor,
    calibration_key,
    save_calibration,
    surface_hausdorff_m,
)
from mannequin.plotting import pyplot, save


def measure(predictor: Predictor, cases) -> list[dict]:
    """One row per (level, command): Hausdorff to the reference prediction [mm] and time [s]."""
    rows = []
    predictor.params["warm_start_max_m"] = 0.0  # every prediction from cold
    for name, q, pr in cases:
        t = time.perf_counter()
        ref = predictor.predict(q, pr, fidelity="reference")
        rows.append(
            {
                "level": "reference",
                "command": name,
                "hausdorff_to_reference_mm": 0.0,
                "time_s": round(time.perf_counter() - t, 3),
            }
        )
        print(f"  {name}: reference {rows[-1]['time_s']:.1f} s ({ref.reason})", flush=True)
        for level in FIDELITIES[:-1]:
            t = time.perf_counter()
            pred = predictor.predict(q, pr, fidelity=level)
            dt = time.perf_counter() - t
            hd = surface_hausdorff_m(pred.skin_vertices, pred.faces, ref.skin_vertices, ref.faces)
            rows.append(
                {
                    "level": level,
                    "command": name,
                    "hausdorff_to_reference_mm": round(1e3 * hd, 3),
                    "time_s": round(dt, 3),
                }
            )
            print(f"  {name}: {level} {1e3 * hd:.2f} mm in {dt:.2f} s", flush=True)
    return rows


def values_of(rows: list[dict]) -> dict:
    """The calibration's ``expected_*`` values: max error [m] and median time [s] per level."""
    out = {}
    for level in FIDELITIES:
        sel = [r for r in rows if r["level"] == level]
        if level != "reference":
            out[f"expected_error_{level}_m"] = max(r["hausdorff_to_reference_mm"] for r in sel) * 1e-3
        out[f"expected_time_{level}_s"] = float(np.median([r["time_s"] for r in sel]))
    return {k: out[k] for k in CALIBRATED}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.bench_calibration")
    ap.add_argument("--out", default="results/bench")
    ap.add_argument("--random-commands", type=int, default=2, help="seeded random commands beside the push")
    ap.add_argument("--no-write", action="store_true", help="measure only; leave the generated calibration")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = {k: v for k, v in node_parameters("deformation_predictor.yaml", "deformation_predictor").items()}
    params = {k: v for k, v in params.items() if k in DEFAULTS}
    predictor = Predictor.from_params(params)
    from mannequin.geometry.robot import load_robot

    cases = _skin_cases(load_robot(), args.random_commands)
    print(f"calibrating {calibration_key(params)} on {len(cases)} commands", flush=True)
    rows = measure(predictor, cases)
    with open(out / "predictor_calibration.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    fig, ax = pyplot().subplots(figsize=(6, 4))
    for level, marker in zip(FIDELITIES[:-1], "s^o"):
        sel = [r for r in rows if r["level"] == level]
        ax.scatter(
            [r["time_s"] for r in sel], [r["hausdorff_to_reference_mm"] for r in sel], marker=marker, label=level
        )
    ax.set(
        xscale="log",
        xlabel="time per prediction [s]",
        ylabel="Hausdorff to the reference level [mm]",
        title="predictor levels on the configured scene",
    )
    ax.legend()
    save(fig, out / "predictor_calibration.png")
    values = values_of(rows)
    for k, v in values.items():
        print(f"{k}: {v:.4g}")
    if not args.no_write:
        names = ", ".join(name for name, _, _ in cases)
        save_calibration(params, values, f"bench/bench_calibration.py on {names}")
        print("wrote src/mannequin/data/predictor_calibration.yaml")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
