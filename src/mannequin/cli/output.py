"""What the ``mannequin`` command prints: plain-text tables of plans, imitations and their
rounds, and JSON (``--json``). Shared by the subcommands in cli/main.py, cli/demo.py and
cli/coverage.py."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Sequence
from typing import Any


def jsonable(obj: Any):
    """``obj`` with dataclasses, arrays and NaN (as None) made JSON-ready."""
    if dataclasses.is_dataclass(obj):
        return jsonable(obj.to_dict() if hasattr(obj, "to_dict") else dataclasses.asdict(obj))
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None  # JSON has no NaN
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return obj


def emit_json(obj: Any) -> None:
    print(json.dumps(jsonable(obj), indent=2, sort_keys=False))


def table(rows: Sequence[Sequence[Any]], header: Sequence[str]) -> str:
    """A plain text table with right-aligned numeric columns."""
    cells = [[str(h) for h in header]] + [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = []
    for n, r in enumerate(cells):
        lines.append("  ".join(c.rjust(w) if n and _numeric(c) else c.ljust(w) for c, w in zip(r, widths)))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _numeric(s: str) -> bool:
    return bool(re.fullmatch(r"[-+]?[\d.]+(e[-+]?\d+)?|nan|-", s))


def _fmt(c: Any) -> str:
    if isinstance(c, float):
        return "-" if not math.isfinite(c) else f"{c:.2f}"
    return str(c)


def _mm(v: float) -> float:
    return v * 1e3 if math.isfinite(v) else math.nan


def region_table(regions, title: str) -> str:
    rows = [(r.region, r.point_count, _mm(r.mean_m), _mm(r.rms_m), _mm(r.p95_m), _mm(r.max_m)) for r in regions]
    return f"{title}\n" + table(rows, ("region", "points", "mean mm", "rms mm", "p95 mm", "max mm"))


def commands_table(joint_names, joint_positions, bar_names, bar_pressure_pa) -> str:
    rows = [(n, f"{p * 1e3:.2f} mm") for n, p in zip(joint_names, joint_positions)]
    rows += [(n, f"{p / 1e3:.1f} kPa") for n, p in zip(bar_names, bar_pressure_pa)]
    return table(rows, ("joint / bar", "command"))


def print_plan(r) -> None:
    print(f"plan: {'ok' if r.success else 'FAILED'}: {r.message}")
    if not r.success:
        return
    print(commands_table(r.joint_names, r.joint_positions, r.bar_names, r.bar_pressure_pa))
    print(
        f"predicted error: mean {_mm(r.predicted_mean_m):.2f} mm, p95 {_mm(r.predicted_p95_m):.2f} mm, "
        f"max {_mm(r.predicted_max_m):.2f} mm  (planning {r.planning_time_s:.2f} s)"
    )
    if r.predicted_regions:
        print(region_table(r.predicted_regions, "predicted error per region"))


def print_imitation(r) -> None:
    state = "CANCELED" if r.canceled else ("ok" if r.success else f"FAILED at {r.failed_stage or '?'}")
    print(f"imitate: {state}: {r.message}")
    if r.stage_names:
        print(table(list(zip(r.stage_names, r.stage_times_s)), ("stage", "time s")))
    if r.joint_names:
        print(commands_table(r.joint_names, r.joint_positions, r.bar_names, r.bar_pressure_pa))
    scanned = (r.planned_scan_mean_m, r.planned_scan_p95_m, r.planned_scan_max_m)  # the achieved's measure
    rows = [
        ("planned", _mm(r.planned_mean_m), _mm(r.planned_p95_m), _mm(r.planned_max_m), math.nan),
        ("planned, as a scan", *map(_mm, scanned), math.nan),
        ("achieved", _mm(r.achieved_mean_m), _mm(r.achieved_p95_m), _mm(r.achieved_max_m), _mm(r.achieved_hausdorff_m)),
    ]
    print(table(rows, ("error", "mean mm", "p95 mm", "max mm", "hausdorff mm")))
    if r.planned_regions:
        print(region_table(r.planned_regions, "planned error per region"))
    if r.achieved_regions:
        print(region_table(r.achieved_regions, "achieved error per region"))
    if r.rounds:
        print(rounds_table(r))
    if r.bag_path:
        print(f"bag: {r.bag_path}")


def rounds_table(r) -> str:
    """One row per scan round: open loop (the plan) first, then the closed loop's corrections."""
    rows = []
    for x in r.rounds:
        kind = "open loop" if x.round == 1 else "closed loop"
        mark = " (kept)" if x.round == r.best_round else ""
        rows.append(
            (
                x.round,
                kind + mark,
                _mm(x.predicted_p95_m),
                _mm(x.achieved_mean_m),
                _mm(x.achieved_p95_m),
                _mm(x.achieved_max_m),
                f"{x.measured_fraction * 100:.0f}",
                x.time_s,
            )
        )
    head = ("round", "", "predicted p95 mm", "mean mm", "p95 mm", "max mm", "measured %", "time s")
    return f"rounds ({r.loop_message})\n" + table(rows, head)
