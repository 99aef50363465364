"""The offline design of the robot (paper II): population -> skin -> patches -> actuators -> bars.

``run_design`` does the whole computation and returns a ``Design``;
``write_design`` writes ``config/robot.yaml`` (the robot description) and its
companion ``mannequin/data/robot_patches.npz`` (average skin vertices, design
faces and the patch of every face).

Correspondence: the population comes from the body model, so every target has
the skin's topology and vertex ``i`` of a target corresponds to vertex ``i`` of
the average; every target is rigidly aligned to the average (Kabsch over all
vertices) before the analysis.  A user scan has no such correspondence until
``mannequin.fitting.scan.fit_scan`` (CLI: ``mannequin fit-scan scan.ply --out
fitted.ply``) puts it into the body model's topology: rigid registration, a
least-squares fit of the model's parameters, and a Laplacian-regularised
non-rigid refinement of the template, in metres and in ``mannequin_base``.  Its
``vertices_m`` (n, 3) are then one more target like a population body: one more
row of the targets' array, aligned to the average by the same Kabsch step (the
fitted ``params`` also let ``BodyModel`` regenerate the body inside the model's
span).

Conventions written to the description (assumptions are named):
* actuator stroke 0..``STROKE_MAX_M``; the patch sits on the unstressed skin at
  ``rest_stroke_m`` (chosen so that the population's strokes fit the range best, or the
  least larger one at which the actuator's housing stays inside the body);
  ``direction`` is the mean push direction t_bar (eq. 10), ``rod_end_m`` the rod's
  attachment under the patch (a point of the patch moved inside by skin + patch
  thickness), ``mount_point_m`` the actuator housing's base, ``ACTUATOR_LENGTH_M``
  behind the retracted rod end, ``housing_height_axis`` the housing's 10 mm axis;
  the rod end and the housing's roll come from ``placement.place_actuators``
  (housing inside the body, housings apart, rod end as near the patch centroid as
  that allows; ``rod_end_offset_m`` its distance from p_bar, which lies under
  the skin for a curved patch); every actuator carries its clearances (m) to the
  inner patch surface (``skin_clearance_m``) and to the nearest other housing or
  rod (``housing_clearance_m``, ``nearest_housing``; negative: overlap) and
  ``buildable`` (false with ``buildable_reason``);
* platform strokes: the 24 shoulder/chest/back/arm actuators ride on the
  platform of their side, which slides along +-y; a target's platform shift is
  half its shoulder-width excess over the rest skin, clipped to the travel; the
  patch strokes are computed after removing that shift;
* jamming bars: two orthogonal bars per patch, centred at the actuator's rod end
  in the patch's tangent plane (``normal``), along the principal directions of
  the patch's mean stretch, length ``BAR_LENGTH_FRACTION`` of the
  patch's extent (at most ``BAR_MAX_LENGTH_M``), width ``BAR_WIDTH_M`` (at most
  ``BAR_WIDTH_FRACTION`` of the cross extent), ``BAR_LAYERS`` filler layers.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time

import numpy as np
from scipy.spatial.transform import Rotation

from mannequin.design import kinematics as K
from mannequin.design import patches as PT
from mannequin.design import placement as PL
from mannequin.design.placement import ACTUATOR_SIZE_M, STROKE_MAX_M
from mannequin.geometry.robot import PATCH_NAMES

MAX_THRUST_N = 30.0
ACTUATOR_LENGTH_M = ACTUATOR_SIZE_M[0]
PATCH_THICKNESS_M = 1.5e-3
PLATFORM_TRAVEL_M = 0.069
PLATFORM_AXES = {"platform_left": (0.0, 1.0, 0.0), "platform_right": (0.0, -1.0, 0.0)}
PLATFORM_REST_SHOULDER_WIDTH_M = 0.322
BAR_LENGTH_FRACTION = 0.7
BAR_MAX_LENGTH_M = 0.060
BAR_WIDTH_M = 0.020
BAR_WIDTH_FRACTION = 0.4
BAR_LAYERS = 15
REPO = pathlib.Path(__file__).resolve().parents[3]
DEFAULT_YAML = REPO / "config" / "robot.yaml"


@dataclasses.dataclass
class Design:
    """Everything the description is made of (metres, radians, frame mannequin_base)."""

    population_size: int
    seed: int
    sexes: list
    avg_vertices: np.ndarray  # (n, 3) rest skin (design resolution)
    faces: np.ndarray  # (m, 3)
    face_patch: np.ndarray  # (m,) 0..26
    patch_platform: list  # 27 x 'platform_left' | 'platform_right' | 'neck'
    patch_region: list  # 27 region names
    centroid: np.ndarray  # (27, 3) p_bar
    normal: np.ndarray  # (27, 3) mean outward normal
    mean_rotation: np.ndarray  # (27, 3, 3) R_bar (eq. 8)
    direction: np.ndarray  # (27, 3) t_bar (eq. 10)
    strokes: np.ndarray  # (k, 27) d (eq. 11), before the rest offset
    rest_stroke: np.ndarray  # (27,)
    platform_shift: np.ndarray  # (k, 2) left, right (metres, outward)
    bars: list  # 54 dicts
    target_measurements: list  # k dicts (None when a body could not be measured)
    rest_measurements: dict
    placement: PL.Placement = None  # housings: rod ends, rolls, clearances, buildable
    run_time_s: float = 0.0
    measure_failures: list = dataclasses.field(default_factory=list)  # (target index, message) not measured


def face_regions(vertex_region: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Region of a face: the majority of its vertices' regions (first vertex on a 3-way tie)."""
    r = vertex_region[faces]
    out = r[:, 0].copy()
    out[r[:, 1] == r[:, 2]] = r[r[:, 1] == r[:, 2], 1]
    return out


def patch_bars(vertices, faces, face_patch, S_mean, normal, centroid):
    """Two orthogonal jamming bars per patch along the principal directions of its mean stretch."""
    bars = []
    for p in range(len(centroid)):
        fm = face_patch == p
        n = normal[p]
        # tangent-plane projection of the patch's mean stretch deviation
        Pn = np.eye(3) - np.outer(n, n)
        A = Pn @ (S_mean[fm].mean(axis=0) - np.eye(3)) @ Pn
        w, V = np.linalg.eigh(0.5 * (A + A.T))
        order = np.argsort(-np.abs(w))
        tang = [V[:, i] for i in order if abs(V[:, i] @ n) < 0.5][:2]
        if len(tang) < 2:
            # no clear principal direction: use any tangent frame
            a = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
            tang = [a / np.linalg.norm(a)]
        a = tang[0] - (tang[0] @ n) * n
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        pts = vertices[np.unique(faces[fm])] - centroid[p]
        ext_a, ext_b = np.ptp(pts @ a), np.ptp(pts @ b)
        for tag, d, ext, cross in (("a", a, ext_a, ext_b), ("b", b, ext_b, ext_a)):
            bars.append(
                {
                    "name": f"{PATCH_NAMES[p]}_{tag}",
                    "patch": PATCH_NAMES[p],
                    "direction": d,
                    "normal": n,
                    "length_m": float(min(BAR_MAX_LENGTH_M, BAR_LENGTH_FRACTION * ext)),
                    "width_m": float(min(BAR_WIDTH_M, BAR_WIDTH_FRACTION * cross)),
                    "layers": BAR_LAYERS,
                }
            )
    return bars


def choose_rest_stroke(d: np.ndarray) -> np.ndarray:
    """Rest stroke per actuator: the offset that puts most of the population's strokes
    ``d`` (k, 27) inside [0, STROKE_MAX_M] (grid search over the offset, 0.5 mm)."""
    grid = np.arange(0.0, STROKE_MAX_M + 1e-9, 5e-4)
    inside = ((d[None] + grid[:, None, None] >= 0) & (d[None] + grid[:, None, None] <= STROKE_MAX_M)).mean(axis=1)
    return grid[np.argmax(inside, axis=0)]


def measure_target(x: np.ndarray, faces: np.ndarray) -> dict:
    """Measurements [m | rad] of one aligned target, vertices ``x`` (n, 3) [m]; ValueError when
    it cannot be measured."""
    import trimesh

    from mannequin.geometry.measure import measure_all

    return measure_all(trimesh.Trimesh(x, faces, process=False))


def measure_targets(
    X: np.ndarray, faces: np.ndarray, *, workers: int | None = 1, scheduler: str | None = None, progress: bool = False
) -> tuple[list, list]:
    """(measurements per target, None where it failed; (index, message) of the failures) of
    the aligned targets ``X`` (k, n, 3) [m], one task a target (``mannequin.sweep.run_per_body``)."""
    import functools

    from mannequin.sweep import failures, run_per_body

    results = run_per_body(
        functools.partial(measure_target, faces=faces),
        list(X),
        workers=workers,
        scheduler=scheduler,
        progress=progress,
        label="design: measuring",
    )
    return [r.value if r.ok else None for r in results], failures(results)


def run_design(
    n: int = 200,
    seed: int = 0,
    measure_population: bool = True,
    log=print,
    *,
    workers: int | None = 1,
    scheduler: str | None = None,
    progress: bool = False,
) -> Design:
    """Design the robot from a seeded population of ``n`` bodies (see module docstring); the
    population's measurements are per-body tasks (``workers``, ``scheduler``, ``progress``: see
    ``mannequin.sweep.run_per_body``)."""
    from mannequin.geometry import skin as SK
    from mannequin.geometry.body import BodyModel, sample_population
    from mannequin.geometry.measure import find_landmarks, measure_all

    t0 = time.time()
    model = BodyModel()
    pop = sample_population(n, seed=seed)
    X = model.vertices([p for _, p in pop])  # (k, n, 3)
    # align every target rigidly to the average (Kabsch over all vertices, iterated
    # with the average once): the analysis sees shape differences, not where the
    # body model happens to anchor them (a scan would be aligned the same way)
    avg = X.mean(axis=0)
    for _ in range(2):
        Ra, ta = K.rigid_fit(X, np.broadcast_to(avg, X.shape))
        X = np.einsum("kij,knj->kni", Ra, X) + ta[:, None, :]
        avg = X.mean(axis=0)
    faces = model.faces
    log(f"population: {n} bodies ({sum(s == 'male' for s, _ in pop)} men), seed {seed}")

    import trimesh

    rest_mesh = trimesh.Trimesh(avg, faces, process=False)
    lm = find_landmarks(rest_mesh)
    region = SK.region_labels(rest_mesh, lm)
    fregion = face_regions(region, faces)

    F = K.deformation_gradients(avg, X, faces)  # (k, m, 3, 3)
    R, S = K.polar(F)
    face_patch = PT.segment(avg[faces].mean(axis=1), fregion, SK.REGION_NAMES, faces, S, seed=seed)
    n_p = PT.N_PATCHES
    log(f"segmented {len(faces)} faces into {n_p} patches")

    plan_region = []
    plan_side = []
    for (reg, s), k in PT.PATCH_PLAN.items():
        plan_region += [reg] * k
        plan_side += [s] * k
    platform = ["neck" if s == 0 else ("platform_left" if s > 0 else "platform_right") for s in plan_side]

    # per patch: vertices, rigid fits to every target, mean rotation, push direction
    fn = np.cross(avg[faces[:, 1]] - avg[faces[:, 0]], avg[faces[:, 2]] - avg[faces[:, 0]])
    centroid = np.zeros((n_p, 3))
    normal = np.zeros((n_p, 3))
    Rbar = np.zeros((n_p, 3, 3))
    tbar = np.zeros((n_p, 3))
    d = np.zeros((len(pop), n_p))

    rest_w = measure_all(rest_mesh, lm)["shoulder_width"]
    meas, failed = [], []
    if measure_population:
        meas, failed = measure_targets(X, faces, workers=workers, scheduler=scheduler, progress=progress)
        log(f"measured {len(meas) - len(failed)} of {len(meas)} bodies")
    widths = np.array([m["shoulder_width"] if m else rest_w for m in meas]) if meas else np.full(len(pop), rest_w)
    shift = np.clip(0.5 * (widths - rest_w), 0.0, PLATFORM_TRAVEL_M)
    platform_shift = np.stack([shift, shift], axis=1)

    for p in range(n_p):
        vid = np.unique(faces[face_patch == p])
        P = avg[vid]
        centroid[p] = P.mean(axis=0)
        nv = fn[face_patch == p].sum(axis=0)
        normal[p] = nv / np.linalg.norm(nv)
        Q = X[:, vid]  # (k, v, 3)
        Rk, _ = K.rigid_fit(np.broadcast_to(P, Q.shape), Q)
        Rbar[p] = K.karcher_mean(Rk)
        qbar = Q.mean(axis=1)
        disp = qbar - centroid[p]
        if platform[p] != "neck":
            side = 1.0 if platform[p] == "platform_left" else -1.0
            disp = disp - side * shift[:, None] * np.array([0.0, 1.0, 0.0])
        # eq. (10) on the actuator's axis: the rest skin is the population's average, so
        # about half the targets lie inside it; their displacement is imitated by
        # retracting along the same axis, so each e_k is taken in the outward hemisphere
        # (the paper's rest skin is at the small end, where all e_k point outward anyway)
        axis_disp = np.where((disp @ normal[p] < 0)[:, None], -disp, disp)
        try:
            tbar[p] = K.mean_direction(axis_disp)
        except ValueError:
            tbar[p] = normal[p]
        # eq. (11) with q_bar corrected for the platform's shift
        d[:, p] = K.strokes(centroid[p] + disp, centroid[p], tbar[p])

    rest = choose_rest_stroke(d)
    bars = patch_bars(avg, faces, face_patch, S.mean(axis=0), normal, centroid)
    t_place = time.time()
    t_skin = SK.SKIN_THICKNESS_M + PATCH_THICKNESS_M
    placement = PL.place_actuators(
        avg,
        faces,
        face_patch,
        centroid,
        normal,
        tbar,
        rest,
        platform,
        t_skin,
        PLATFORM_AXES,
        PLATFORM_TRAVEL_M,
        log=log,
    )
    # an actuator whose housing cannot stay inside the body gets the least rest stroke (a deeper
    # housing, on a 1 mm grid) that fits: a buildable robot is worth a few points of coverage;
    # the cost is said in the reason and the log
    raised = {}
    for p in np.flatnonzero(~placement.buildable & (placement.skin_clearance_m < PL.SKIN_CLEARANCE_M)):
        s_fit = PL.rest_stroke_to_fit(
            p, avg, faces, face_patch, centroid[p], normal[p], tbar[p], rest[p], t_skin, cand=placement.candidates[p]
        )
        if s_fit is None:
            placement.reason[p] += "; no rest stroke up to the full stroke would make it fit"
            continue
        cov = [float(((d[:, p] + s0 >= 0) & (d[:, p] + s0 <= STROKE_MAX_M)).mean()) for s0 in (s_fit, rest[p])]
        raised[p] = (rest[p], s_fit, cov)
        rest[p] = s_fit
    if raised:
        placement = PL.place_actuators(
            avg,
            faces,
            face_patch,
            centroid,
            normal,
            tbar,
            rest,
            platform,
            t_skin,
            PLATFORM_AXES,
            PLATFORM_TRAVEL_M,
            log=log,
        )
        for p, (old, new, cov) in raised.items():
            note = (
                f"rest stroke raised from {1e3 * old:.1f} to {1e3 * new:.1f} mm so the housing stays inside "
                f"the body (population within limits {cov[0]:.2f} instead of {cov[1]:.2f})"
            )
            placement.reason[p] = note if placement.buildable[p] else f"{placement.reason[p]}; {note}"
            log(f"{PATCH_NAMES[p]}: {note}")
    log(
        f"placed the actuator housings in {time.time() - t_place:.1f} s: "
        f"{int(placement.buildable.sum())} of {n_p} buildable"
    )
    out = Design(
        population_size=n,
        seed=seed,
        sexes=[s for s, _ in pop],
        avg_vertices=avg,
        faces=faces,
        face_patch=face_patch,
        patch_platform=platform,
        patch_region=plan_region,
        centroid=centroid,
        normal=normal,
        mean_rotation=Rbar,
        direction=tbar,
        strokes=d,
        rest_stroke=rest,
        platform_shift=platform_shift,
        bars=bars,
        target_measurements=meas,
        rest_measurements=measure_all(rest_mesh, lm),
        placement=placement,
        measure_failures=failed,
    )
    out.run_time_s = time.time() - t0
    return out


def _vec(v, nd=6):
    return [round(float(x), nd) for x in v]


def description_dict(design: Design, patch_data_name: str = "robot_patches.npz") -> dict:
    """The robot description as plain YAML-able data."""
    from mannequin.geometry import skin as SK

    pl = design.placement
    actuators = []
    names = PATCH_NAMES[: len(design.centroid)]
    for p in range(len(design.centroid)):
        t = design.direction[p]
        d = design.strokes[:, p] + design.rest_stroke[p]
        actuators.append(
            {
                "name": names[p],
                "patch": p,
                "region": design.patch_region[p],
                "platform": design.patch_platform[p],
                "mount_point_m": _vec(pl.mount_point[p]),
                "rod_end_m": _vec(pl.rod_end[p]),
                "direction": _vec(t),
                "housing_height_axis": _vec(pl.frame[p][:, 2]),
                "rod_end_offset_m": round(float(pl.offset_m[p]), 6),
                "skin_clearance_m": round(float(pl.skin_clearance_m[p]), 6),
                "housing_clearance_m": round(float(pl.housing_clearance_m[p]), 6),
                "nearest_housing": names[pl.nearest[p]],
                "buildable": bool(pl.buildable[p]),
                "buildable_reason": pl.reason[p],
                "patch_centroid_m": _vec(design.centroid[p]),
                "patch_normal": _vec(design.normal[p]),
                "mean_rotation_xyzw": _vec(Rotation.from_matrix(design.mean_rotation[p]).as_quat()),
                "stroke_min_m": 0.0,
                "stroke_max_m": STROKE_MAX_M,
                "rest_stroke_m": round(float(design.rest_stroke[p]), 6),
                "max_thrust_n": MAX_THRUST_N,
                "population_stroke_p05_m": round(float(np.percentile(d, 5)), 6),
                "population_stroke_p95_m": round(float(np.percentile(d, 95)), 6),
                "population_within_limits": round(float(((d >= 0) & (d <= STROKE_MAX_M)).mean()), 4),
            }
        )
    steppers = []
    for name, axis in PLATFORM_AXES.items():
        steppers.append(
            {
                "name": name,
                "axis": list(axis),
                "travel_min_m": 0.0,
                "travel_max_m": PLATFORM_TRAVEL_M,
                "rest_m": 0.0,
                "step_angle_rad": round(float(np.radians(1.8)), 8),
                "holding_torque_nm": 0.45,
                "actuators": [a["name"] for a in actuators if a["platform"] == name],
            }
        )
    # the bars are glued under the patch and held by the actuator rod (paper Fig. 6b): both
    # bars of a patch are centred at its rod end, lying in the patch's tangent plane
    rod_ends = {a["name"]: a["rod_end_m"] for a in actuators}
    bars = [
        {
            "name": b["name"],
            "patch": b["patch"],
            "centre_m": rod_ends[b["patch"]],
            "direction": _vec(b["direction"]),
            "normal": _vec(b["normal"]),
            "length_m": round(b["length_m"], 6),
            "width_m": round(b["width_m"], 6),
            "layers": b["layers"],
        }
        for b in design.bars
    ]
    rm = {k: round(float(v), 6) for k, v in design.rest_measurements.items()}
    return {
        "frame": "mannequin_base",
        "units": "SI (metres, radians, newtons)",
        "generated_by": "mannequin design (mannequin.design.cli)",
        "population": {
            "size": design.population_size,
            "seed": design.seed,
            "men": int(sum(s == "male" for s in design.sexes)),
            "women": int(sum(s == "female" for s in design.sexes)),
        },
        "skin": {
            "thickness_m": SK.SKIN_THICKNESS_M,
            "gap_width_m": SK.GAP_WIDTH_M,
            "patch_data": patch_data_name,
            "resolutions": list(SK.RESOLUTIONS),
            "rest_measurements": rm,
            "paper_robot_measurements": {
                "shoulder_width": 0.322,
                "shoulder_slope": round(float(np.radians(20.0)), 6),
                "shoulder_thickness": 0.195,
                "neck_circumference": 0.310,
                "arm_circumference": 0.291,
            },
        },
        "joints": [a["name"] for a in actuators] + [s["name"] for s in steppers],
        "actuators": actuators,
        "steppers": steppers,
        "jamming_bars": bars,
        "assumptions": {
            "actuator_length_m": ACTUATOR_LENGTH_M,
            "actuator_size_m": list(ACTUATOR_SIZE_M),
            "rod_diameter_m": PL.ROD_DIAMETER_M,
            "housing_skin_clearance_min_m": PL.SKIN_CLEARANCE_M,
            "housing_gap_min_m": PL.HOUSING_GAP_M,
            "patch_thickness_m": PATCH_THICKNESS_M,
            "platform_rest_shoulder_width_m": PLATFORM_REST_SHOULDER_WIDTH_M,
            "platform_shift_rule": "half the target's shoulder-width excess over the rest skin, clipped to travel",
            "rest_stroke_rule": "offset maximising the population's strokes inside [0, stroke_max]",
            "housing_rule": f"housing box {ACTUATOR_SIZE_M} m from the mount point to the retracted rod end, rod "
            f"{PL.ROD_DIAMETER_M} m square swept over the stroke; housing >= {PL.SKIN_CLEARANCE_M} m "
            f"inside the inner patch surface, >= {PL.HOUSING_GAP_M} m from other housings/rods "
            f"(platforms over their travel); rod end on its patch >= {PL.ATTACH_MARGIN_M} m from "
            f"its border, nearest the patch centroid (see mannequin/design/placement.py)",
            "bar_rule": f"two orthogonal bars along principal stretch directions, length "
            f"{BAR_LENGTH_FRACTION} x extent "
            f"<= {BAR_MAX_LENGTH_M} m, width <= {BAR_WIDTH_M} m",
        },
    }


def write_design(design: Design, yaml_path=DEFAULT_YAML, patch_path=None) -> tuple[pathlib.Path, pathlib.Path]:
    """Write the description YAML and its companion npz; returns both paths."""
    import yaml

    from mannequin.geometry import skin as SK

    yaml_path = pathlib.Path(yaml_path)
    patch_path = pathlib.Path(patch_path) if patch_path else SK.PATCH_DATA
    patch_path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        patch_path,
        average_vertices_m=design.avg_vertices,
        design_faces=design.faces.astype(np.int32),
        face_patch=design.face_patch.astype(np.int16),
    )
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    data = description_dict(design, patch_data_name=patch_path.name)
    header = (
        "# Robot description of the mannequin shoulder, generated by `mannequin design`.\n"
        "# Do not edit by hand: regenerate with `mannequin design` (see mannequin/design/pipeline.py).\n"
    )
    yaml_path.write_text(header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=110))
    SK._design_data.cache_clear()
    SK.labelled_surface.cache_clear()
    SK.build_skin.cache_clear()
    return yaml_path, patch_path
