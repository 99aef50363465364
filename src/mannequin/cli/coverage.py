"""``mannequin coverage``: Table-I-like coverage of the population, a chart, and the paper's claims."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from mannequin.plotting import pyplot, save

UNITS = {"shoulder_slope": ("deg", 180.0 / math.pi)}


def _u(k):
    return UNITS.get(k, ("mm", 1e3))


def ranges_table(ranges: dict, rest: dict | None = None) -> str:
    """This robot's imitable ranges (the ones the checks use) beside the paper's Table I."""
    from mannequin.cli.output import table
    from mannequin.planning.targets import TABLE_I_RANGES

    rows = []
    for k, (lo, hi) in ranges.items():
        unit, s = _u(k)
        plo, phi = TABLE_I_RANGES[k]
        r = (rest or {}).get(k, math.nan)
        rows.append(
            (
                k,
                f"{lo * s:.0f}-{hi * s:.0f} {unit}",
                f"{r * s:.0f} {unit}" if math.isfinite(r) else "-",
                f"{plo * s:.0f}-{phi * s:.0f} {unit}",
            )
        )
    return table(rows, ("dimension", "this robot (used by the checks)", "rest skin", "paper Table I"))


def coverage_table(cov) -> str:
    from mannequin.cli.output import table
    from mannequin.planning.coverage import PAPER_COVERAGE

    rows = []
    for k, _c in cov.covered.items():
        unit, s = _u(k)
        if k in cov.measurements:
            lo, hi = cov.ranges[k]
            rng = f"{lo * s:.0f}-{hi * s:.0f} {unit}"
            mm, sm = cov.stats(k, "male")
            mf, sf = cov.stats(k, "female")
            men, women = f"{mm * s:.0f} ± {sm * s:.0f}", f"{mf * s:.0f} ± {sf * s:.0f}"
        elif k == "planned":
            rng, men, women = f"p95 <= {cov.tolerance_m * 1e3:.1f} mm", "", ""
        else:
            rng, men, women = "every dimension", "", ""
        pm, pw = PAPER_COVERAGE.get(k, (math.nan, math.nan))
        paper = f"{pm:.0%} / {pw:.0%}" if math.isfinite(pm) else "-"
        rows.append((k, rng, men, women, f"{cov.fraction(k, 'male'):.0%}", f"{cov.fraction(k, 'female'):.0%}", paper))
    rows.append(
        (
            "failed bodies",
            "not measured" + (" or planned" if cov.planned_p95_m is not None else ""),
            "",
            "",
            *(_failed_of(cov, sex) for sex in ("male", "female")),
            "-",
        )
    )
    return table(
        rows,
        (
            "dimension",
            "imitable range",
            "men mean ± sd",
            "women mean ± sd",
            "men covered",
            "women covered",
            "paper men / women",
        ),
    )


def _failed_of(cov, sex: str) -> str:
    """ "f of n": failed bodies of ``sex`` out of its bodies."""
    n = sum(s == sex for s in cov.sexes)
    return f"{sum(cov.sexes[i] == sex for i, _ in cov.failures)} of {n}"


def coverage_chart(cov, path: Path) -> Path:
    plt = pyplot()

    from mannequin.planning.coverage import PAPER_COVERAGE

    keys = list(cov.covered)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [3, 2]})
    x = np.arange(len(keys))
    for j, (sex, color) in enumerate((("male", "tab:blue"), ("female", "tab:red"))):
        ax.bar(
            x + (j - 0.5) * 0.38,
            [100 * cov.fraction(k, sex) for k in keys],
            0.38,
            color=color,
            label=f"{'men' if sex == 'male' else 'women'} (ours)",
        )
        px = [i for i, k in enumerate(keys) if k in PAPER_COVERAGE]
        ax.scatter(
            np.array(px) + (j - 0.5) * 0.38,
            [100 * PAPER_COVERAGE[keys[i]][j] for i in px],
            marker="D",
            color="k",
            zorder=3,
            label="paper" if j == 0 else None,
        )
    ax.set_xticks(x, [k.replace("_", "\n") for k in keys], fontsize=8)
    ax.set_ylabel("population covered [%]")
    ax.set_ylim(0, 105)
    ax.set_title(f"coverage of {len(cov.sexes)} population bodies (this robot's ranges)")
    ax.legend(fontsize=8)
    k = "shoulder_width"
    lo, hi = cov.ranges[k]
    for sex, color in (("male", "tab:blue"), ("female", "tab:red")):
        v = cov.measurements[k][np.asarray(cov.sexes) == sex]
        ax2.hist(v[np.isfinite(v)] * 1e3, bins=20, alpha=0.5, color=color, label=sex)
    ax2.axvspan(lo * 1e3, hi * 1e3, color="g", alpha=0.12, label="imitable")
    ax2.set_xlabel("shoulder width [mm]")
    ax2.set_ylabel("bodies")
    ax2.legend(fontsize=8)
    save(fig, path, dpi=120)
    return path


def derive(args) -> Path:
    """``--derive``: measure this robot's ranges (planning.coverage.derive_ranges), write them."""
    from mannequin.config import config_dir
    from mannequin.planning.coverage import derive_ranges
    from mannequin.planning.targets import DERIVED_RANGES_FILE

    path = Path(args.ranges_out) if args.ranges_out else config_dir() / DERIVED_RANGES_FILE
    print(
        f"coverage: deriving this robot's imitable ranges ({args.fidelity}, {args.corners} random corners, "
        f"{args.inside} points inside) ...",
        file=sys.stderr,
    )
    d = derive_ranges(
        fidelity=args.fidelity,
        corners=args.corners,
        inside=args.inside,
        seed=args.seed,
        log=lambda s: print(f"coverage: {s}", file=sys.stderr),
    )
    path.write_text(d.to_yaml())
    print(
        f"coverage: {d.measured} of {d.samples} predicted skins measured in {d.time_s:.0f} s; ranges written to {path}",
        file=sys.stderr,
    )
    return path


def run_coverage(args) -> int:
    from mannequin.planning.coverage import coverage
    from mannequin.planning.targets import derived_ranges, ranges_source

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if getattr(args, "derive", False):
        derive(args)
    rest = _rest_measurements()
    planned, note = _planned_fidelity(args)
    if note:
        print(f"coverage: {note}", file=sys.stderr)
    print(f"coverage: measuring {2 * args.bodies} population bodies (seed {args.seed}) ...", file=sys.stderr)
    cov = coverage(
        args.bodies,
        args.seed,
        planned=planned,
        tolerance_m=args.tolerance_mm * 1e-3,
        workers=getattr(args, "workers", None),
        scheduler=getattr(args, "scheduler", None),
        progress=True,
    )
    cov.note = note
    source = ranges_source()
    chart = coverage_chart(cov, out / "coverage.png")
    from mannequin.planning.targets import TABLE_I_RANGES

    doc = {
        **cov.to_dict(),
        "ranges_used": source,
        "derived_ranges": derived_ranges(),
        "table_i_ranges": TABLE_I_RANGES,
        "rest_measurements": rest,
    }
    (out / "coverage.json").write_text(json.dumps(doc, indent=2))
    if args.json:
        from mannequin.cli.output import emit_json

        emit_json({**doc, "chart": str(chart)})
    else:
        print(f"imitable ranges: the checks use {source}")
        print(ranges_table(cov.ranges, rest))
        print()
        print(coverage_table(cov))
        sw = "shoulder_width"
        print(
            f"\nshoulder width: ours {cov.fraction(sw, 'male'):.0%} men / {cov.fraction(sw, 'female'):.0%} women, "
            f"paper 50% / 70%"
        )
        print(f"{failures_line(cov)}; {cov.time_s:.1f} s")
        if note:
            print(note)
        print(f"chart: {chart}")
    return 0


def _planned_fidelity(args) -> tuple[str | None, str]:
    """(fidelity of the planned criterion or None, a note why it does not run): ``--planned``
    needs the shoulder-skin robot model, checked here once (cached: in process the bodies
    reuse it) rather than failing every body."""
    if not args.planned:
        return None, "planned criterion not run (add --planned: one plan per body on the shoulder skin)"
    try:
        from mannequin.planning import cached_robot_model

        cached_robot_model("skin", "laplacian")
    except Exception as exc:  # noqa: BLE001 - the dimension criterion does not need it
        return None, f"planned criterion not run: shoulder-skin robot model unavailable ({type(exc).__name__}: {exc})"
    return "laplacian", ""


def failures_line(cov) -> str:
    """ "N of M bodies failed: body i (sex): reason; ..." or "all M bodies measured"."""
    from mannequin.sweep import failure_summary

    return (
        failure_summary(cov.failures, len(cov.sexes), [f"body {i} ({s})" for i, s in enumerate(cov.sexes)])
        or f"all {len(cov.sexes)} bodies measured"
    )


def _rest_measurements() -> dict:
    """The rest skin's measurements (config/robot.yaml, written by `mannequin design`)."""
    import yaml

    from mannequin.config import config_dir

    try:
        doc = yaml.safe_load((config_dir() / "robot.yaml").read_text()) or {}
    except (OSError, FileNotFoundError):
        return {}
    return {k: float(v) for k, v in ((doc.get("skin") or {}).get("rest_measurements") or {}).items()}
