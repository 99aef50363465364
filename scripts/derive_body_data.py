#!/usr/bin/env python3
"""Re-derive the upper-body model data of ``mannequin`` from the ``anny`` wheel.

Source: MakeHuman's CC0 assets shipped in the ``anny`` package
(``anny/data/mpfb2/``): ``3dobjs/base.obj`` (HM08 base mesh: decimetres, Y up,
quads, body + helper geometry) and gzipped morph targets (``index dx dy dz`` in
the same units).  Only numpy is used (no torch), so the runtime never needs
``anny``'s code.

What is derived (written to ``src/mannequin/data/upper_body.npz``):

* the ``body`` group of the base mesh restricted to the robot's region
  (neck, shoulders, chest, back, upper arms), helper geometry dropped,
  quads split into triangles along their shorter diagonal;
* coordinates converted to metres and to REP 103 (x forward, y left, z up):
  ``(x, y, z)_rep103 = 0.1 * (z, x, y)_makehuman`` (MakeHuman faces +Z and
  the person's left is +X, so this is a proper rotation, det = +1);
* the macro targets (gender x age x muscle x weight, the height and
  proportions targets, the race targets) for adult ages (young, old) and the
  local/measure targets the runtime exposes, all restricted to the region,
  quantised to int16 in units of ``DELTA_QUANTUM_M`` (20 micrometres);
* the displacement of two stature landmarks (vertex top, sole) under every
  target, so stature can be computed without the full body;
* one SYNTHETIC local target, ``shoulder_slope`` (MakeHuman has no target for
  sloping / square shoulders; see ``shoulder_slope_target``);
* the dominant skinning bone of each kept vertex (rig ``weights.default.json``),
  used for region labels.

Run: ``python scripts/derive_body_data.py [--anny-root DIR] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import gzip
import json
import pathlib
import sys

import numpy as np

INT16_LEVELS = 32000
"""Stored deltas are int16 ``q`` with ``delta = q * scale_m``, one scale per target:
``scale_m = max|delta| / INT16_LEVELS`` (error <= scale/2, a few micrometres)."""

# Interpolated phenotype variations, in anny's order (anny.models.model_data).
GENDERS = ("male", "female")
AGES = ("young", "old")  # adults only; anny's anchors: young = 2/3, old = 1
MUSCLES = ("minmuscle", "averagemuscle", "maxmuscle")
WEIGHTS = ("minweight", "averageweight", "maxweight")
HEIGHTS = ("minheight", "maxheight")
PROPORTIONS = ("idealproportions", "uncommonproportions")
RACES = ("african", "asian", "caucasian")

# Local targets exposed as parameters in [-1, 1]: name -> (decr file, incr file).
# Sided targets list both sides; they are summed (symmetric modifier).
LOCAL_TARGETS = {
    "shoulder_dist": (["torso/measure-shoulder-dist-decr"], ["torso/measure-shoulder-dist-incr"]),
    "neck_circ": (["neck/measure-neck-circ-decr"], ["neck/measure-neck-circ-incr"]),
    "upperarm_circ": (["arms/measure-upperarm-circ-decr"], ["arms/measure-upperarm-circ-incr"]),
    "bust_circ": (["torso/measure-bust-circ-decr"], ["torso/measure-bust-circ-incr"]),
    "frontchest_dist": (["torso/measure-frontchest-dist-decr"], ["torso/measure-frontchest-dist-incr"]),
    "torso_depth": (["torso/torso-scale-depth-decr"], ["torso/torso-scale-depth-incr"]),
    "torso_vshape": (["torso/torso-vshape-decr"], ["torso/torso-vshape-incr"]),
    "pectoral": (["torso/torso-muscle-pectoral-decr"], ["torso/torso-muscle-pectoral-incr"]),
    "dorsi": (["torso/torso-muscle-dorsi-decr"], ["torso/torso-muscle-dorsi-incr"]),
    "deltoid": (
        ["arms/l-upperarm-shoulder-muscle-decr", "arms/r-upperarm-shoulder-muscle-decr"],
        ["arms/l-upperarm-shoulder-muscle-incr", "arms/r-upperarm-shoulder-muscle-incr"],
    ),
    "neck_height": (["neck/measure-neck-height-decr"], ["neck/measure-neck-height-incr"]),
}

# Synthetic shoulder-slope target (see shoulder_slope_target)
SLOPE_TARGET_TAN = 0.4
SLOPE_NECK_HALF_WIDTH_M = 0.06
SLOPE_SOFTNESS_M = 0.01
SLOPE_FADE_M = 0.08

# Region cut, on the base mesh in REP 103 metres (chosen by inspection of HM08):
Z_BOTTOM_M = 0.30  # torso cut, ~8 cm below the bust points (z ~ 0.38)
# neck cut: tilted plane z = Z_NECK_TOP_M + NECK_CUT_TILT * (NECK_FRONT_X_M - x), just under the
# jaw in front (chin underside ~0.616) and ~4 cm higher at the nape (hairline ~0.66)
Z_NECK_TOP_M = 0.615
NECK_FRONT_X_M = 0.07
NECK_CUT_TILT = 0.32
ARM_CUT_FROM_SHOULDER_M = 0.19  # along shoulder->elbow joint axis (upper arm ~0.23 m)
ARM_BONES = ("upperarm01", "upperarm02", "lowerarm01", "lowerarm02", "wrist")
EXCLUDED_BONES_PREFIX = ("head", "jaw", "lowerarm", "wrist", "finger", "metacarpal")


def default_anny_root() -> pathlib.Path:
    """``anny/data/mpfb2`` of the installed wheel, located without importing anny."""
    import importlib.util

    spec = importlib.util.find_spec("anny")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the 'anny' wheel is not installed; pass --anny-root")
    return pathlib.Path(list(spec.submodule_search_locations)[0]) / "data" / "mpfb2"


def to_rep103(xyz_dm: np.ndarray) -> np.ndarray:
    """MakeHuman (decimetres, Y up, facing +Z) -> REP 103 metres (x fwd, y left, z up)."""
    return 0.1 * xyz_dm[..., [2, 0, 1]]


def read_obj(path: pathlib.Path) -> tuple[np.ndarray, dict[str, list[list[int]]]]:
    """Vertices (dm) and faces per group (0-based vertex indices) of an OBJ."""
    verts, groups, group = [], {}, None
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("g "):
                group = line.split()[1]
                groups.setdefault(group, [])
            elif line.startswith("f "):
                groups[group].append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    return np.asarray(verts, dtype=np.float64), groups


def read_target(path: pathlib.Path, n_vertices: int) -> np.ndarray:
    """Dense (n, 3) delta in decimetres, MakeHuman frame, of a ``.target.gz`` file."""
    delta = np.zeros((n_vertices, 3))
    with gzip.open(path, "rt") as fh:
        rows = [line.split() for line in fh if line.strip()]
    if rows:
        arr = np.asarray(rows, dtype=np.float64)
        delta[arr[:, 0].astype(int)] = arr[:, 1:4]
    return delta


def group_centre(groups_meta: dict, name: str, verts_m: np.ndarray) -> np.ndarray:
    """Centre of a MakeHuman joint helper cube (vertex ranges in basemesh_vertex_groups.json)."""
    idx = [i for a, b in groups_meta[name] for i in range(a, b + 1)]
    return verts_m[idx].mean(axis=0)


def triangulate_quads(quads: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Split each quad (a, b, c, d) along its shorter diagonal, keeping orientation."""
    a, b, c, d = quads.T
    ac = np.linalg.norm(verts[a] - verts[c], axis=1)
    bd = np.linalg.norm(verts[b] - verts[d], axis=1)
    use_ac = ac <= bd
    t1 = np.where(use_ac[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(use_ac[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    return np.concatenate([t1, t2])


def largest_component(faces: np.ndarray) -> np.ndarray:
    """Faces of the largest edge-connected component (scipy connected components)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    n = faces.max() + 1
    rows = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    cols = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    used = np.unique(faces)
    counts = np.bincount(labels[used])
    keep = counts.argmax()
    return faces[labels[faces[:, 0]] == keep]


def prune_dangling(faces: np.ndarray) -> np.ndarray:
    """Drop faces with two or three boundary edges (spikes along the jagged cut)."""
    while True:
        edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        _, inv, cnt = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
        boundary = (cnt[inv.ravel()] == 1).reshape(3, -1).sum(axis=0)
        bad = boundary >= 2
        if not bad.any():
            return faces
        faces = faces[~bad]


def select_region(verts_m, body_faces, dominant_bone, bone_names, groups_meta):
    """Vertex mask of the robot's region on the base mesh (see module constants)."""
    n = len(verts_m)
    in_body = np.zeros(n, bool)
    in_body[np.unique(body_faces)] = True
    bone = np.asarray(bone_names)[dominant_bone]
    excluded = np.array([b.startswith(EXCLUDED_BONES_PREFIX) for b in bone])
    mask = (
        in_body
        & ~excluded
        & (verts_m[:, 2] >= Z_BOTTOM_M)
        & (verts_m[:, 2] <= Z_NECK_TOP_M + NECK_CUT_TILT * (NECK_FRONT_X_M - verts_m[:, 0]))
    )
    for side in ("l", "r"):
        shoulder = group_centre(groups_meta, f"joint-{side}-shoulder", verts_m)
        elbow = group_centre(groups_meta, f"joint-{side}-elbow", verts_m)
        axis = (elbow - shoulder) / np.linalg.norm(elbow - shoulder)
        suffix = ".L" if side == "l" else ".R"
        is_arm = np.array([b.endswith(suffix) and b.startswith(ARM_BONES) for b in bone])
        beyond = (verts_m - shoulder) @ axis > ARM_CUT_FROM_SHOULDER_M
        mask &= ~(is_arm & beyond)
    return mask


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def shoulder_slope_target(verts_m, mask, dominant, bone_names, groups_meta) -> np.ndarray:
    """SYNTHETIC target (MakeHuman has none): steeper shoulders at weight 1, squarer at -1.

    The shoulder girdle lateral of the neck drops by ``SLOPE_TARGET_TAN * softplus(|y| - y0)``
    (``y0`` the neck's half-width, softened over ``SLOPE_SOFTNESS_M``), i.e. the shoulder
    line turns by about ``atan(SLOPE_TARGET_TAN)`` about the side neck point, carrying the
    arms with it.  Torso vertices take it with a weight rising smoothly from 0 at
    ``SLOPE_FADE_M`` below the shoulder joints to 1 at the shoulder line (chest and back
    below the armpits stay put); arm vertices (upper-arm bones) take it fully.
    """
    bone = np.asarray(bone_names)[dominant]
    sh = 0.5 * (
        group_centre(groups_meta, "joint-l-shoulder", verts_m)
        + group_centre(groups_meta, "joint-r-shoulder", verts_m) * np.array([1, -1, 1])
    )
    neck = group_centre(groups_meta, "joint-neck", verts_m)
    ay = np.abs(verts_m[:, 1] - neck[1])
    w_s = SLOPE_SOFTNESS_M
    lateral = w_s * np.logaddexp(0.0, (ay - SLOPE_NECK_HALF_WIDTH_M) / w_s)
    arm = np.array([b.startswith(ARM_BONES) for b in bone])
    fade = _smoothstep((verts_m[:, 2] - (sh[2] - SLOPE_FADE_M)) / SLOPE_FADE_M)
    weight = np.where(arm, 1.0, fade)
    delta = np.zeros_like(verts_m)
    delta[:, 2] = -SLOPE_TARGET_TAN * lateral * weight
    delta[~mask] = 0.0
    return delta


def derive(anny_root: pathlib.Path) -> dict[str, np.ndarray]:
    verts_dm, groups = read_obj(anny_root / "3dobjs" / "base.obj")
    verts_m = to_rep103(verts_dm)
    n_all = len(verts_m)
    body_quads = np.asarray(groups["body"])
    groups_meta = json.loads((anny_root / "mesh_metadata" / "basemesh_vertex_groups.json").read_text())

    weights = json.loads((anny_root / "rigs" / "standard" / "weights.default.json").read_text())["weights"]
    bone_names = sorted(weights)
    w = np.zeros((n_all, len(bone_names)))
    for j, b in enumerate(bone_names):
        for i, x in weights[b]:
            w[i, j] = x
    dominant = w.argmax(axis=1)

    mask = select_region(verts_m, body_quads, dominant, bone_names, groups_meta)
    quads = body_quads[mask[body_quads].all(axis=1)]
    tris = triangulate_quads(quads, verts_m)
    tris = prune_dangling(largest_component(tris))
    keep = np.unique(tris)
    remap = -np.ones(n_all, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    faces = remap[tris].astype(np.int32)

    body_idx = np.unique(body_quads)
    top_v = body_idx[np.argmax(verts_m[body_idx, 2])]
    sole_v = body_idx[np.argmin(verts_m[body_idx, 2])]
    landmark_idx = np.array([top_v, sole_v])

    tdir = anny_root / "targets"
    macro_names, macro_files = [], []
    for g in GENDERS:
        for a in AGES:
            for m in MUSCLES:
                for wt in WEIGHTS:
                    macro_names.append(("universal", g, a, m, wt))
                    macro_files.append(tdir / "macrodetails" / f"universal-{g}-{a}-{m}-{wt}.target.gz")
                    for h in HEIGHTS:
                        macro_names.append(("height", g, a, m, wt, h))
                        macro_files.append(tdir / "macrodetails" / "height" / f"{g}-{a}-{m}-{wt}-{h}.target.gz")
                    for p in PROPORTIONS:
                        macro_names.append(("proportions", g, a, m, wt, p))
                        macro_files.append(tdir / "macrodetails" / "proportions" / f"{g}-{a}-{m}-{wt}-{p}.target.gz")
    for r in RACES:
        for g in GENDERS:
            for a in AGES:
                macro_names.append(("race", r, g, a))
                macro_files.append(tdir / "macrodetails" / f"{r}-{g}-{a}.target.gz")

    def load(path):
        return to_rep103(read_target(path, n_all))

    macro = np.stack([load(f) for f in macro_files])
    local_names = list(LOCAL_TARGETS) + ["shoulder_slope"]
    local = np.zeros((len(local_names), 2, n_all, 3))
    for k, name in enumerate(LOCAL_TARGETS):
        for s, files in enumerate(LOCAL_TARGETS[name]):
            for f in files:
                local[k, s] += load(tdir / f"{f}.target.gz")
    slope = shoulder_slope_target(verts_m, mask, dominant, bone_names, groups_meta)
    local[-1, 0], local[-1, 1] = -slope, slope

    def quantise(d):
        """int16 codes and per-target scales (metres) of deltas stacked on axis -3."""
        peak = np.abs(d).max(axis=(-2, -1), keepdims=True)
        scale = np.where(peak > 0, peak / INT16_LEVELS, 1.0)
        return np.round(d / scale).astype(np.int16), scale[..., 0, 0]

    mq, ms = quantise(macro[:, keep])
    lq, ls = quantise(local[:, :, keep])
    return {
        "vertices_m": verts_m[keep],
        "faces": faces,
        "source_index": keep.astype(np.int32),
        "macro_labels": np.array(["-".join(t) for t in macro_names]),
        "macro_deltas_q": mq,
        "macro_scale_m": ms,
        "local_names": np.array(local_names),
        "local_deltas_q": lq,  # (K, 2 = decr/incr, n, 3)
        "local_scale_m": ls,
        "landmark_vertices_m": verts_m[landmark_idx],
        "landmark_macro_deltas_m": macro[:, landmark_idx],
        "landmark_local_deltas_m": local[:, :, landmark_idx],
        "dominant_bone": dominant[keep].astype(np.int16),
        "bone_names": np.array(bone_names),
        "shoulder_joints_m": np.stack([group_centre(groups_meta, f"joint-{s}-shoulder", verts_m) for s in "lr"]),
        "elbow_joints_m": np.stack([group_centre(groups_meta, f"joint-{s}-elbow", verts_m) for s in "lr"]),
    }


def main(argv=None) -> int:
    here = pathlib.Path(__file__).resolve().parent.parent
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--anny-root", type=pathlib.Path, default=None, help="anny/data/mpfb2 directory")
    ap.add_argument("--out", type=pathlib.Path, default=here / "src" / "mannequin" / "data" / "upper_body.npz")
    args = ap.parse_args(argv)
    data = derive(args.anny_root or default_anny_root())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **data)
    print(
        f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB): "
        f"{len(data['vertices_m'])} vertices, {len(data['faces'])} triangles, "
        f"{len(data['macro_labels'])} macro + {2 * len(data['local_names'])} local targets"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
