"""The operator command ``mannequin``: every subcommand is a client of the running graph.

    mannequin imitate --target body.ply [--record] [--skip-scan] [--rounds N] [--tolerance 4mm]
    mannequin imitate --scan customer.ply [--units mm|m] [--up z|y]   (fit-scan, then the trial)
    mannequin imitate --measurements shoulder_width=400mm,shoulder_slope=20deg
    mannequin plan --target body.ply [--method per_patch]
    mannequin predict [--strokes 0.01,...] [--joint patch_05=12mm ...] [--bar bar_05a=-80kPa ...]
    mannequin evaluate --scan scan.ply --target body.ply [--heatmap err.png]
    mannequin status | estop | record start|stop
    mannequin design ...            (offline: mannequin.design.cli)
    mannequin urdf [--out FILE|-]   (offline: the robot's URDF, generated from robot.yaml)
    mannequin demo --out DIR        (starts the mock graph itself, runs a trial, exits)
    mannequin coverage [--out DIR] [--derive] [--workers N | --scheduler tcp://HOST:8786]  (offline: this
                                    robot's imitable ranges beside Table I, and which population bodies it
                                    can imitate; the bodies as Dask tasks, see mannequin.sweep)
    mannequin fit-scan scan.ply --out fitted.ply [--no-refine] [--units mm|m] [--up z|y]  (offline: a scan in
                                    the body model's topology)

``--json`` prints one JSON document on stdout (progress goes to stderr). Exit codes:
0 ok, 1 the graph reported a failure, 2 usage / bad input, 3 graph unreachable or timeout.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Sequence

from mannequin.cli.output import (
    _mm,
    emit_json,
    jsonable,
    print_imitation,
    print_plan,
    region_table,
    table,
)
from mannequin.sweep import add_sweep_arguments

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3

_UNITS = {
    "": 1.0,
    "m": 1.0,
    "cm": 1e-2,
    "mm": 1e-3,
    "rad": 1.0,
    "deg": math.pi / 180.0,
    "pa": 1.0,
    "kpa": 1e3,
    "mpa": 1e6,
}


class UsageError(ValueError):
    """Bad command-line input (exit code 2)."""


def parse_quantity(text: str) -> float:
    """A number with an optional unit suffix (m, cm, mm, rad, deg, Pa, kPa, MPa) -> SI float."""
    m = re.fullmatch(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([a-zA-Z]*)\s*", text)
    if not m:
        raise UsageError(f"not a number with an optional unit: {text!r}")
    unit = m.group(2).lower()
    if unit not in _UNITS:
        raise UsageError(f"unknown unit {m.group(2)!r} in {text!r}; use one of m, cm, mm, rad, deg, Pa, kPa, MPa")
    return float(m.group(1)) * _UNITS[unit]


def parse_assignments(text: str | Sequence[str] | None) -> dict[str, float]:
    """``"a=1mm,b=2"`` (or a list of such) -> {"a": 0.001, "b": 2.0}."""
    if not text:
        return {}
    parts = [text] if isinstance(text, str) else list(text)
    out: dict[str, float] = {}
    for chunk in parts:
        for item in filter(None, (s.strip() for s in chunk.split(","))):
            if "=" not in item:
                raise UsageError(f"expected name=value, got {item!r}")
            k, v = item.split("=", 1)
            out[k.strip()] = parse_quantity(v)
    return out


# ----------------------------------------------------------------------------- subcommands


def _client(args):
    from mannequin.client import Mannequin

    return Mannequin(node_name="mannequin_cli", timeout_s=args.timeout)


def _target_kwargs(args) -> dict:
    if bool(args.target) == bool(args.measurements):
        raise UsageError("give exactly one of --target FILE or --measurements name=value,...")
    if args.target:
        return {"target": args.target}
    return {"measurements": parse_assignments(args.measurements)}


def cmd_plan(args) -> int:
    kw = _target_kwargs(args)

    def progress(predictions, elapsed_s):
        if sys.stderr.isatty():
            print(f"\rplanning: {predictions} skin predictions, {elapsed_s:.1f} s", end="", file=sys.stderr, flush=True)

    with _client(args) as robot:
        r = robot.plan(method=args.method, timeout_s=args.call_timeout, feedback_callback=progress, **kw)
    if sys.stderr.isatty():
        print(file=sys.stderr)
    emit_json(r) if args.json else print_plan(r)
    return EXIT_OK if r.success else EXIT_FAILED


def _fit_customer_scan(args) -> tuple[str, dict]:
    """``imitate --scan``: fit-scan the customer's scan (mannequin.fitting.scan); (path of the
    fitted body, the fit's summary). UsageError for a bad scan, EXIT_FAILED-worthy
    ValueError when the fit is not trusted (nothing is imitated then)."""
    import inspect
    import os
    import tempfile

    from mannequin.fitting.scan import fit_scan_file

    kwargs = {}
    accepted = inspect.signature(fit_scan_file).parameters
    for name, default in (("units", "m"), ("up", "z")):
        value = getattr(args, name)
        if name in accepted:
            kwargs[name] = value
        elif value != default:
            raise UsageError(f"--{name} {value}: this fit-scan reads scans in metres, Z up only")
    print(f"fit-scan {args.scan} ({args.units}, {args.up} up) ...", file=sys.stderr, flush=True)
    try:
        fit = fit_scan_file(args.scan, **kwargs)
    except ValueError as exc:
        hint = {
            "millimetres": " (a scan in millimetres: --units mm)",
            "too small": " (a scan in metres read as millimetres? --units m)",
        }
        extra = "" if "--units" in str(exc) else next((h for k, h in hint.items() if k in str(exc)), "")
        raise UsageError(f"fit-scan: {exc}{extra}") from None
    path = args.fitted or os.path.join(tempfile.mkdtemp(prefix="mannequin_fit_"), "fitted.ply")
    fit.mesh().export(path)
    summary = {**fit.to_dict(), "fitted_path": os.path.abspath(path), "scan": os.path.abspath(args.scan)}
    print(
        f"fit-scan: {'trusted' if fit.trusted else 'NOT TRUSTED'}: {fit.message}; fitted body -> {path}",
        file=sys.stderr,
        flush=True,
    )
    if not fit.trusted:
        raise _NotTrusted(summary)
    return path, summary


class _NotTrusted(Exception):
    def __init__(self, summary: dict):
        super().__init__(summary["message"])
        self.summary = summary


def cmd_imitate(args) -> int:
    if args.scan is None and (args.units != "m" or args.up != "z" or args.fitted):
        raise UsageError("--units, --up and --fitted go with --scan")
    if args.rounds is not None and args.rounds < 1:
        raise UsageError(f"--rounds must be >= 1, got {args.rounds}")
    tolerance = parse_quantity(args.tolerance) if args.tolerance else 0.0
    if not tolerance >= 0:
        raise UsageError(f"--tolerance must be >= 0, got {args.tolerance}")
    fit = None
    if args.scan:
        try:
            path, fit = _fit_customer_scan(args)
        except _NotTrusted as exc:
            if args.json:
                emit_json(
                    {"success": False, "message": f"fit-scan not trusted, nothing imitated: {exc}", "fit": exc.summary}
                )
            else:
                print(f"imitate: FAILED at fit-scan: the fit is not trusted, nothing imitated: {exc}")
            return EXIT_FAILED
        kw = {"target": path}
    else:
        kw = _target_kwargs(args)

    def progress(fb):
        print(
            f"[{fb.stage_index}/{fb.stage_count}] {fb.stage:<9s} {fb.progress * 100:5.1f}%  {fb.detail}",
            file=sys.stderr,
            flush=True,
        )

    with _client(args) as robot:
        handle = robot.imitate(
            record=args.record,
            skip_scan=args.skip_scan,
            tolerance_m=args.tolerance_mm * 1e-3,
            rounds=args.rounds or 0,
            p95_tolerance_m=tolerance,
            wait=False,
            feedback_callback=progress,
            **kw,
        )
        if not hasattr(handle, "result"):  # rejected goal: an ImitationResult already
            r = handle
        else:
            try:
                r = handle.result(args.call_timeout)
            except KeyboardInterrupt:
                print("interrupted: canceling the trial (the commander stops the drivers)", file=sys.stderr)
                handle.cancel()
                r = handle.result(30.0)
    if args.json:
        emit_json(r if fit is None else {**jsonable(r), "fit": fit})
    else:
        print_imitation(r)
    return EXIT_OK if r.success else EXIT_FAILED


def cmd_predict(args) -> int:
    from mannequin.geometry.robot import JOINT_NAMES

    joints: dict[str, float] = {}
    if args.strokes:
        values = [parse_quantity(v) for v in ",".join(args.strokes).split(",") if v.strip()]
        if len(values) not in (27, 29):
            raise UsageError(f"--strokes needs 27 or 29 values, got {len(values)}")
        joints.update(zip(JOINT_NAMES, values))
    joints.update(parse_assignments(args.joint))
    bars = parse_assignments(args.bar)
    with _client(args) as robot:
        r = robot.predict(
            joints or None,
            bar_pressure_pa=bars,
            fidelity=args.fidelity,
            tolerance_m=args.tolerance_mm * 1e-3,
            publish_marker=args.marker,
            timeout_s=args.call_timeout,
        )
    if r.success and args.out:
        import trimesh

        trimesh.Trimesh(r.skin_vertices_m, r.skin_faces, process=False).export(args.out)
    if args.json:
        emit_json(r)
    else:
        print(f"predict: {'ok' if r.success else 'FAILED'}: {r.message}")
        if r.success:
            print(
                table(
                    [
                        ("fidelity", r.fidelity_used),
                        ("expected error mm", _mm(r.expected_error_m)),
                        ("iterations", r.iterations),
                        ("converged", r.converged),
                        ("max displacement mm", _mm(r.max_displacement_m)),
                        ("skin vertices", len(r.skin_vertices_m)),
                    ],
                    ("quantity", "value"),
                )
            )
            print(table(list(zip(r.stage_names, r.stage_times_s)), ("stage", "time s")))
            if args.out:
                print(f"skin written to {args.out}")
    return EXIT_OK if r.success else EXIT_FAILED


def cmd_evaluate(args) -> int:
    with _client(args) as robot:
        r = robot.evaluate(
            args.scan,
            args.target,
            skip_global=args.skip_global,
            heatmap_path=args.heatmap or "",
            timeout_s=args.call_timeout,
        )
    if args.json:
        emit_json(r)
    else:
        print(f"evaluate: {'ok' if r.success else 'FAILED'}: {r.message}")
        if r.success:
            print(
                table(
                    [
                        ("trusted", r.trusted),
                        ("fitness", r.fitness),
                        ("inlier rmse mm", _mm(r.inlier_rmse_m)),
                        ("mean mm", _mm(r.mean_m)),
                        ("p95 mm", _mm(r.p95_m)),
                        ("hausdorff mm", _mm(r.hausdorff_m)),
                        ("time s", r.time_s),
                    ],
                    ("quantity", "value"),
                )
            )
            if r.regions:
                print(region_table(r.regions, "error per region (scan -> target)"))
            if r.heatmap_path:
                print(f"heat map: {r.heatmap_path}")
    return EXIT_OK if r.success else EXIT_FAILED


def cmd_status(args) -> int:
    from mannequin.client import GraphUnavailable

    with _client(args) as robot:
        s = robot.status(listen_s=args.listen)
    if not s.nodes:
        raise GraphUnavailable(
            f"no mannequin node found on the graph (ROS_DOMAIN_ID {_domain()}): start it with `mannequin_launch --mock`"
        )
    if args.json:
        emit_json(s)
        return EXIT_OK
    print(f"nodes: {', '.join(s.nodes)}")
    print(table([(k, "yes" if v else "MISSING") for k, v in s.available.items()], ("entry point", "available")))
    if s.joint_positions:
        print(table([(k, f"{v * 1e3:.2f} mm") for k, v in s.joint_positions.items()], ("joint", "position")))
    if s.jamming:
        print(
            table(
                [
                    (k, f"{v['pressure_pa'] / 1e3:.1f}", f"{v['setpoint_pa'] / 1e3:.1f}", v["jammed"], v["settled"])
                    for k, v in s.jamming.items()
                ],
                ("bar", "kPa", "setpoint kPa", "jammed", "settled"),
            )
        )
    if s.diagnostics:
        levels = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
        print(
            table(
                [(d["name"], levels.get(d["level"], d["level"]), d["message"]) for d in s.diagnostics],
                ("device", "level", "message"),
            )
        )
    return EXIT_OK


def _domain() -> str:
    import os

    return os.environ.get("ROS_DOMAIN_ID", "0")


def cmd_estop(args) -> int:
    with _client(args) as robot:
        r = robot.estop()
    emit_json(r) if args.json else print(f"estop: {'ok' if r.success else 'FAILED'}: {r.message}")
    return EXIT_OK if r.success else EXIT_FAILED


def cmd_record(args) -> int:
    with _client(args) as robot:
        r = robot.record_start() if args.action == "start" else robot.record_stop()
    if args.json:
        emit_json(r)
    else:
        print(f"record {args.action}: {'ok' if r.success else 'FAILED'}: {r.message}")
        for k, v in r.fields.items():
            print(f"  {k}: {v}")
    return EXIT_OK if r.success else EXIT_FAILED


def cmd_design(args) -> int:
    try:
        from mannequin.design.cli import main as design_main
    except ImportError as exc:
        print(f"mannequin design: the design tools are not available ({exc})", file=sys.stderr)
        return EXIT_FAILED
    rc = design_main(list(args.design_args))
    return int(rc or 0)


def cmd_urdf(args) -> int:
    """Offline: the URDF of the robot description (mannequin.design.urdf), to a file or stdout."""
    from mannequin.design.urdf import urdf_from_config, write_urdf

    if args.out == "-":
        print(urdf_from_config(args.robot)[0], end="")
    else:
        print(f"wrote {write_urdf(args.robot, args.out)}")
    return EXIT_OK


def cmd_demo(args) -> int:
    from mannequin.cli.demo import run_demo

    return run_demo(args)


def cmd_coverage(args) -> int:
    try:
        from mannequin.cli.coverage import run_coverage
    except ImportError as exc:
        print(f"mannequin coverage: not available yet ({exc})", file=sys.stderr)
        return EXIT_FAILED
    return run_coverage(args)


def cmd_fit_scan(args) -> int:
    """Offline: fit the body model to a scan file (mannequin.fitting.scan), write the mesh."""
    from mannequin.fitting.scan import FitConfig, fit_scan_file

    config = FitConfig(refine_iterations=0) if args.no_refine else FitConfig()
    try:
        r = fit_scan_file(args.scan, config, units=args.units, up=args.up)
    except ValueError as exc:
        hint = {
            "millimetres": " (a scan in millimetres: --units mm)",
            "too small": " (a scan in metres read as millimetres? --units m)",
        }
        raise UsageError(str(exc) + next((h for k, h in hint.items() if k in str(exc)), "")) from None
    if args.out:
        r.mesh().export(args.out)
    if args.json:
        emit_json({**r.to_dict(), "out": args.out or ""})
    else:
        print(f"fit-scan: {'ok' if r.trusted else 'NOT TRUSTED'}: {r.message}")
        rows = [
            (name, _mm(s.mean_m), _mm(s.p95_m), _mm(s.max_m))
            for name, s in (
                ("imitated region (judged)", r.region_residuals),
                ("fitted mesh, inliers", r.residuals),
                ("body model, inliers", r.parametric_residuals),
            )
        ]
        print(table(rows, ("scan -> surface", "mean mm", "p95 mm", "max mm")))
        print(
            f"sex {r.sex} (fitted gender {r.params['gender']:.3f}; template {r.template}), region covered "
            f"{r.region_coverage:.0%}, scan read as {args.units}, {args.up} up"
        )
        print(table([(k, f"{v:.3f}") for k, v in r.params.items()], ("body parameter", "value")))
        if args.out:
            print(
                f"fitted mesh ({len(r.vertices_m)} vertices, body-model topology, metres, mannequin_base) "
                f"written to {args.out}"
            )
    return EXIT_OK if r.trusted else EXIT_FAILED


# ----------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    # SUPPRESS: the option may come before or after the subcommand without one overriding the other.
    common.add_argument(
        "--json", action="store_true", default=argparse.SUPPRESS, help="print one JSON document on stdout"
    )
    common.add_argument(
        "--timeout",
        type=float,
        default=argparse.SUPPRESS,
        metavar="S",
        help="seconds to wait for the graph's servers (default 10)",
    )
    p = argparse.ArgumentParser(
        prog="mannequin",
        parents=[common],
        description="Operate the shape-changing mannequin shoulder.",
        epilog="exit codes: 0 ok, 1 failure reported by the graph, 2 usage, 3 graph unreachable / timeout",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    def target_opts(sp):
        g = sp.add_mutually_exclusive_group(required=True)
        g.add_argument("--target", metavar="FILE", help="target body mesh (PLY/OBJ/STL, metres, Z up)")
        g.add_argument(
            "--measurements",
            metavar="K=V,...",
            help="body measurements, SI or with units: shoulder_width=400mm,shoulder_slope=20deg,...",
        )
        sp.add_argument(
            "--call-timeout",
            type=float,
            default=600.0,
            metavar="S",
            help="seconds to wait for the answer (default 600)",
        )
        return g

    sp = sub.add_parser("imitate", parents=[common], help="make the robot imitate a body (the whole trial)")
    target_opts(sp).add_argument(
        "--scan", metavar="FILE", help="a customer's scan (any pose): fit-scan it, then imitate the fitted body"
    )
    sp.add_argument("--units", choices=("m", "mm"), default="m", help="--scan: length unit of the scan (default m)")
    sp.add_argument("--up", choices=("z", "y"), default="z", help="--scan: the scan's up axis (default z)")
    sp.add_argument("--fitted", metavar="FILE", help="--scan: write the fitted body here (default: a temporary file)")
    sp.add_argument(
        "--rounds",
        type=int,
        metavar="N",
        help="scan rounds at most, the plan's (open loop) included: 1 = open loop, more = corrections "
        "from the scan (default: the commander's loop.max_rounds)",
    )
    sp.add_argument(
        "--tolerance",
        metavar="P95",
        help="the loop stops once the achieved p95 is at or below this, e.g. 4mm (default: the "
        "commander's loop.tolerance_m)",
    )
    sp.add_argument("--record", action="store_true", help="record the trial as a rosbag2")
    sp.add_argument("--skip-scan", action="store_true", help="stop after settle (no scan / evaluation)")
    sp.add_argument(
        "--tolerance-mm",
        type=float,
        default=0.0,
        help="accuracy asked of the predictor in the predict stage [mm]; 0 = default",
    )
    sp.set_defaults(func=cmd_imitate)

    sp = sub.add_parser("plan", parents=[common], help="plan commands for a body, without moving")
    target_opts(sp)
    sp.add_argument("--method", choices=("lsq", "per_patch"), default="lsq")
    sp.set_defaults(func=cmd_plan)

    sp = sub.add_parser("predict", parents=[common], help="predict the skin for joint positions")
    sp.add_argument(
        "--strokes",
        metavar="V",
        nargs="+",
        help="27 strokes (platforms at rest) or 29 joint positions in canonical order, "
        "comma- or space-separated, units allowed (12mm)",
    )
    sp.add_argument("--joint", action="append", metavar="NAME=V", help="one joint position, repeatable")
    sp.add_argument("--bar", action="append", metavar="NAME=P", help="one bar pressure (e.g. -80kPa), repeatable")
    sp.add_argument("--fidelity", default="", choices=("", "laplacian", "fem_pass", "coupled", "reference"))
    sp.add_argument("--tolerance-mm", type=float, default=0.0)
    sp.add_argument("--marker", action="store_true", help="publish the skin on /deformation/skin")
    sp.add_argument("--out", metavar="FILE", help="write the predicted skin mesh here")
    sp.add_argument("--call-timeout", type=float, default=300.0, metavar="S")
    sp.set_defaults(func=cmd_predict)

    sp = sub.add_parser("evaluate", parents=[common], help="align a scan to a target and measure the error")
    sp.add_argument("--scan", required=True, metavar="FILE")
    sp.add_argument("--target", required=True, metavar="FILE")
    sp.add_argument("--skip-global", action="store_true", help="trust the scan's pose: ICP refinement only")
    sp.add_argument(
        "--heatmap",
        metavar="PNG",
        help="heat map file name, relative to the evaluator's results directory (printed where it was written)",
    )
    sp.add_argument("--call-timeout", type=float, default=120.0, metavar="S")
    sp.set_defaults(func=cmd_evaluate)

    sp = sub.add_parser("status", parents=[common], help="nodes, entry points, joints, jamming, diagnostics")
    sp.add_argument("--listen", type=float, default=2.0, metavar="S", help="seconds to listen to topics")
    sp.set_defaults(func=cmd_status)

    sp = sub.add_parser("estop", parents=[common], help="stop every actuator, stepper and valve now")
    sp.set_defaults(func=cmd_estop)

    sp = sub.add_parser(
        "record",
        parents=[common],
        help="start / stop a trial recording (the bag is named <bag_prefix>_<UTC time>, see trial_recorder)",
    )
    sp.add_argument("action", choices=("start", "stop"))
    sp.set_defaults(func=cmd_record)

    sp = sub.add_parser("design", help="offline design tools (patches, actuator poses)", add_help=False)
    sp.add_argument("design_args", nargs=argparse.REMAINDER)
    sp.set_defaults(func=cmd_design)

    sp = sub.add_parser("urdf", help="write the robot's URDF (generated from robot.yaml, offline)")
    sp.add_argument(
        "--out", metavar="FILE", help="where to write it (default: mannequin.urdf beside robot.yaml; - prints it)"
    )
    sp.add_argument("--robot", metavar="YAML", help="robot description (default: the configured robot.yaml)")
    sp.set_defaults(func=cmd_urdf)

    sp = sub.add_parser(
        "demo", parents=[common], help="start the mock graph, imitate a population body, record, plot, exit"
    )
    sp.add_argument("--out", default="results/demo", metavar="DIR")
    sp.add_argument("--seed", type=int, default=7, help="population sample of the demo body")
    sp.add_argument(
        "--budget",
        type=float,
        default=900.0,
        metavar="S",
        help="overall time limit [s] (the closed loop scans up to 3 times)",
    )
    sp.add_argument("--offline", action="store_true", help="do not start a graph: run the pipeline in-process")
    sp.set_defaults(func=cmd_demo)

    sp = sub.add_parser("coverage", parents=[common], help="which population bodies the robot can imitate")
    sp.add_argument("--out", default="results/coverage", metavar="DIR")
    sp.add_argument("--bodies", type=int, default=100, help="bodies per sex (~0.2 s each to measure)")
    sp.add_argument(
        "--tolerance-mm", type=float, default=10.0, help="--planned: imitated when the predicted p95 error <= this [mm]"
    )
    sp.add_argument(
        "--planned",
        action="store_true",
        help="also plan every body on the shoulder skin (Laplacian refine, ~1 s a body)",
    )
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument(
        "--derive",
        action="store_true",
        help="first derive this robot's imitable ranges from its predicted skin (rest pose, joint limits,"
        " region extremes, random corners) and write them (config/imitable_ranges.yaml)",
    )
    sp.add_argument(
        "--fidelity",
        default="laplacian",
        choices=("laplacian", "fem_pass", "coupled"),
        help="--derive: predictor level of the skins measured (default laplacian, the planner's)",
    )
    sp.add_argument("--corners", type=int, default=16, help="--derive: random corners of the joint box")
    sp.add_argument("--inside", type=int, default=32, help="--derive: random points inside the joint box")
    sp.add_argument("--ranges-out", metavar="FILE", help="--derive: write the ranges here instead of config/")
    add_sweep_arguments(sp)
    sp.set_defaults(func=cmd_coverage)

    sp = sub.add_parser(
        "fit-scan", parents=[common], help="fit the body model to a scan: a mesh in the body model's topology (offline)"
    )
    sp.add_argument(
        "scan",
        metavar="SCAN",
        help="scan point cloud or mesh (PLY/PCD/XYZ/OBJ/STL, any pose; a mesh is sampled on its faces, by area)",
    )
    sp.add_argument("--out", metavar="FILE", help="write the fitted mesh here (PLY/OBJ/STL)")
    sp.add_argument(
        "--no-refine",
        action="store_true",
        help="the body model at the fitted parameters only (no non-rigid refinement)",
    )
    sp.add_argument("--units", choices=("m", "mm"), default="m", help="length unit of the scan file (default m)")
    sp.add_argument(
        "--up",
        choices=("z", "y"),
        default="z",
        help="the scan's up axis (default z; y: a Y-up export, x right, z forward)",
    )
    sp.set_defaults(func=cmd_fit_scan)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)  # exits 2 on a usage error
    if args.command == "design":  # everything after `design` belongs to the design tool
        args.design_args = list(extra) + list(args.design_args)
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.json = getattr(args, "json", False)
    args.timeout = getattr(args, "timeout", 10.0)
    from mannequin.client import GraphUnavailable

    try:
        return int(args.func(args))
    except (UsageError, ValueError) as exc:
        print(f"mannequin {args.command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (GraphUnavailable, TimeoutError) as exc:
        print(f"mannequin {args.command}: graph unreachable: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except KeyboardInterrupt:
        print(f"mannequin {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
