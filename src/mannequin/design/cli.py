"""``mannequin design``: regenerate the robot description from scratch.

    mannequin design [--population N] [--seed S] [--out config/robot.yaml]
                     [--patch-data FILE] [--figures DIR | --no-figures]
                     [--workers N | --scheduler tcp://HOST:8786]

Prints the run time and the population size. The population's measurements are one Dask
task a body (``mannequin.sweep``: a local cluster of one worker per core by default,
``--workers 1`` in process).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time


def build_parser() -> argparse.ArgumentParser:
    from mannequin.design.pipeline import DEFAULT_YAML, REPO
    from mannequin.sweep import add_sweep_arguments

    ap = argparse.ArgumentParser(prog="mannequin design", description=__doc__.splitlines()[0])
    ap.add_argument("--population", type=int, default=200, help="number of bodies (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="population seed (default 0)")
    ap.add_argument("--out", type=pathlib.Path, default=DEFAULT_YAML, help="robot description YAML")
    ap.add_argument(
        "--patch-data",
        type=pathlib.Path,
        default=None,
        help="companion npz (default: mannequin/data/robot_patches.npz)",
    )
    ap.add_argument(
        "--figures",
        type=pathlib.Path,
        default=REPO / "results" / "design",
        help="directory for the PNG figures (default results/design)",
    )
    ap.add_argument("--no-figures", action="store_true", help="skip the figures")
    ap.add_argument(
        "--calibration-out",
        type=pathlib.Path,
        default=None,
        help="where to cache the population calibration (default: mannequin/data/population_calibration.npz)",
    )
    add_sweep_arguments(ap)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.population < 2:
        print("mannequin design: --population must be at least 2", file=sys.stderr)
        return 2
    from mannequin.design.pipeline import run_design, write_design
    from mannequin.geometry.body import save_population_calibration

    t0 = time.time()
    design = run_design(args.population, seed=args.seed, workers=args.workers, scheduler=args.scheduler, progress=True)
    try:
        print(f"wrote {save_population_calibration(*([args.calibration_out] if args.calibration_out else []))}")
    except OSError as exc:  # read-only install: the calibration is recomputed per process
        print(f"population calibration not cached: {exc}")
    yaml_path, npz_path = write_design(design, args.out, args.patch_data)
    print(f"wrote {yaml_path} and {npz_path}")
    from mannequin.design.urdf import write_urdf

    print(f"wrote {write_urdf(yaml_path)}")
    if not args.no_figures:
        from mannequin.design.figures import write_figures

        for p in write_figures(design, args.figures):
            print(f"wrote {p}")
    rm = design.rest_measurements
    print(
        "rest skin: "
        + ", ".join(
            f"{k} {v * 1000:.0f} mm" if k != "shoulder_slope" else f"{k} {v * 57.29578:.1f} deg" for k, v in rm.items()
        )
    )
    if design.measure_failures:
        from mannequin.sweep import failure_summary

        print(failure_summary(design.measure_failures, design.population_size))
    print(f"population size {design.population_size} (seed {design.seed}); run time {time.time() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
