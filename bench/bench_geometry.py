"""Geometry benchmark: body generation, population sampling, measurements, fit-scan, skin building.

Writes results/bench/geometry.csv (operation, size, seconds) and prints it.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path


def _timed(fn, *a, **k):
    t = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t


def main(out_dir: str = "results/bench") -> int:
    from mannequin.geometry import skin as SK
    from mannequin.geometry.body import BodyModel, population_calibration, sample_population
    from mannequin.geometry.measure import measure_all

    rows = []
    model = BodyModel()
    _, t = _timed(population_calibration, "male")
    _, t2 = _timed(population_calibration, "female")
    rows.append(("population_calibration (both sexes, once per process)", 2, t + t2))
    pop, t = _timed(sample_population, 500, 0)
    rows.append(("sample_population", 500, t))
    X, t = _timed(model.vertices, [p for _, p in pop])
    rows.append(("BodyModel.vertices (batch)", 500, t))
    meshes = [model.body(p) for _, p in pop[:20]]
    t = time.perf_counter()
    for m in meshes:
        measure_all(m)
    rows.append(("measure_all per body", 20, (time.perf_counter() - t) / 20))
    # fit-scan of a coarse whole-body mesh export (fitting.fullbody around a population
    # body, ~16k vertices, sampled on its faces at 2.5 mm): the whole of `mannequin fit-scan`
    import tempfile

    import trimesh

    from mannequin.fitting.fullbody import full_body
    from mannequin.fitting.scan import fit_scan_file

    fv, ff = full_body(model.vertices(pop[3][1]), model.faces)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scan.ply"
        trimesh.Trimesh(fv * 1000.0, ff, process=False).export(path)
        r, t = _timed(fit_scan_file, path, units="mm")
    rows.append(
        (
            f"fit_scan_file, whole-body mesh in mm [{len(fv)} vertices, {r.scan['points']} points, region p95 "
            f"{r.region_residuals.p95_m * 1e3:.2f} mm]",
            1,
            t,
        )
    )
    for res in SK.RESOLUTIONS:
        SK.build_skin.cache_clear()
        s, t = _timed(SK.build_skin, res)
        rows.append(
            (
                f"build_skin({res!r}) [{len(s.vertices)} vertices, {len(s.tets)} tets, "
                f"min dihedral {s.quality['min_dihedral_deg']:.2f} deg]",
                1,
                t,
            )
        )
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    with open(Path(out_dir) / "geometry.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["operation", "n", "seconds"])
        w.writerows(rows)
    for r in rows:
        print(f"{r[0]:<90} n={r[1]:<4} {r[2]:8.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
