"""Layered skin / patch / jamming-bar scenes as plain arrays for the predictor.

A ``Scene`` is one conforming tetrahedral mesh of the three layers: skin
tets, patch tets and bar tets share nodes where they touch, which is the
paper's glue (patch outer surface adhered to the skin, bars glued to the
patch inner surface, Fig. 6b).  Load path (DESIGN.md §5): each actuator's
push enters only at the rod nodes, the inner face of its bars under the
rod mount; the rest of the patch bends around the bars under the skin's
tension, so bar stiffness (jamming) changes the shape.

Scenes here are built on a structured (u, v, w) grid: u, v span the sheet,
w runs through the thickness (w = 0 is the patch/skin interface, skin in
w > 0, patch and bars in w < 0), and a ``mapping`` sends (u, v, w) to 3-D.
``square_scene`` is the paper's validation sample (§II.C); ``sheet_scene``
with a curved mapping is a shoulder-like stand-in until the real skin exists.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mannequin.geometry.robot import PATCH_NAMES, STEPPER_NAMES

from . import meshing
from .neohookean import orient_tets

SKIN, PATCH, BAR = 0, 1, 2


@dataclass
class Scene:
    """Arrays describing one layered mesh (SI units).

    nodes_m (N, 3) rest positions; tets (T, 4); body (T,) SKIN/PATCH/BAR;
    patch_of_tet (T,) patch index or -1; bar_of_tet (T,) bar index or -1
    (crossing cells of two bars belong to the stiffer one at solve time:
    ``bar_of_tet2`` holds the second bar or -1); surface_faces (F, 3) outer
    skin triangles; surface_nodes (n,) nodes on the outer skin surface, and
    surface_faces_local (F, 3) into them; fixed_nodes held at rest;
    rod_nodes[i] where actuator i pushes; patch_nodes[i] all nodes of patch i
    (patch and its bars); push_dir (A, 3) unit push directions; platform (A,)
    0 / 1 for the left / right platform, -1 for none; platform_dir (2, 3)
    unit directions of positive platform motion; joint_names (A + 2);
    bar_names; surface_patch (n,) patch under each surface node or -1 (gap);
    bar_cover, bar_cover2 (T,): the fraction of a bar cell's footprint that
    bar_of_tet / bar_of_tet2 covers (None: 1, cells aligned with the bars), so
    that the cells carry a bar's in-plane stiffness integral whatever the mesh.
    """

    nodes_m: np.ndarray
    tets: np.ndarray
    body: np.ndarray
    patch_of_tet: np.ndarray
    bar_of_tet: np.ndarray
    bar_of_tet2: np.ndarray
    surface_faces: np.ndarray
    fixed_nodes: np.ndarray
    rod_nodes: list
    patch_nodes: list
    push_dir: np.ndarray
    platform: np.ndarray
    platform_dir: np.ndarray
    joint_names: list
    bar_names: list
    name: str = "scene"
    resolution_m: float = float("nan")
    meta: dict = field(default_factory=dict)

    surface_patch: np.ndarray | None = None
    bar_cover: np.ndarray | None = None
    bar_cover2: np.ndarray | None = None

    def __post_init__(self):
        self.surface_nodes = np.unique(self.surface_faces)
        remap = -np.ones(self.nodes_m.shape[0], dtype=np.int64)
        remap[self.surface_nodes] = np.arange(self.surface_nodes.size)
        self.surface_faces_local = remap[self.surface_faces]
        if self.surface_patch is None:
            # skin vertex over a patch: its nearest patch node lies within the skin thickness
            from scipy.spatial import cKDTree

            pn = np.concatenate(self.patch_nodes)
            owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(self.patch_nodes)])
            d, j = cKDTree(self.nodes_m[pn]).query(self.nodes_m[self.surface_nodes])
            thick = self.meta.get("skin_thickness_m", np.median(d))
            self.surface_patch = np.where(d <= 1.05 * thick, owner[j], -1)
        self.surface_patch = np.asarray(self.surface_patch, dtype=np.int64)
        t = self.tets.shape[0]
        self.bar_cover = np.ones(t) if self.bar_cover is None else np.asarray(self.bar_cover, float)
        self.bar_cover2 = np.ones(t) if self.bar_cover2 is None else np.asarray(self.bar_cover2, float)

    @property
    def n_actuators(self):
        return len(self.rod_nodes)

    @property
    def n_joints(self):
        return len(self.joint_names)

    def joint_matrix(self):
        """(A, 3, J): displacement of actuator i's rod per unit joint j [m/m] (``joint_matrix``)."""
        return joint_matrix(self.push_dir, self.platform, self.platform_dir, self.n_joints)


def joint_matrix(push_dir, platform, platform_dir, n_joints):
    """(A, 3, J): displacement of actuator i's rod per unit joint j [m/m].

    u_i = q_i t_i + q_(A + p_i) e_(p_i): the stroke pushes along t_i (push_dir (A, 3)) and
    the platform p_i carrying actuator i (platform (A,), -1 for none) slides the whole
    actuator along e_p (platform_dir (2, 3)).
    """
    a = len(push_dir)
    m = np.zeros((a, 3, n_joints))
    m[np.arange(a), :, np.arange(a)] = push_dir
    for i in range(a):
        if platform[i] >= 0:
            m[i, :, a + platform[i]] = platform_dir[platform[i]]
    return m


def _grid_levels(lo, hi, h, must=()):
    """Sorted grid coordinates from lo to hi with spacing <= h including ``must`` values."""
    must = np.round(np.asarray(list(must), float), 12)
    base = np.round(np.linspace(lo, hi, int(np.ceil((hi - lo) / h - 1e-9)) + 1), 12)
    # drop regular points closer than h/3 to a required line: no sliver cells
    if must.size:
        near = np.min(np.abs(base[:, None] - must[None, :]), axis=1) < h / 3
        near[[0, -1]] = False
        base = base[~near]
    pts = np.union1d(base, must)
    return pts[(pts >= lo - 1e-12) & (pts <= hi + 1e-12)]


def sheet_scene(
    us,
    vs,
    patches,
    bars,
    rods,
    skin_thickness_m,
    patch_thickness_m,
    bar_thickness_m,
    layers=(2, 2, 2),
    mapping=None,
    push_dir=None,
    platform=None,
    platform_dir=None,
    fixed=None,
    name="sheet",
    resolution_m=float("nan"),
    joint_names=None,
    bar_names=None,
):
    """Build a layered Scene on the tensor grid us x vs.

    patches: list of predicates inside(u, v) -> bool array, one per patch;
    bars: list of (patch_index, inside(u, v)); rods: list, per patch, of
    inside(u, v) for the rod mount footprint; layers: elements through the
    skin, patch and bar thickness; mapping(u, v, w) -> (x, y, z) (default:
    identity); fixed(u, v) -> bool for skin boundary nodes held at rest
    (default: the outer rim of the grid); push_dir (A, 3) (default: the
    mapped w direction at the rod centre); platform (A,), platform_dir (2, 3).
    """
    ns, np_, nb = layers
    ws = np.r_[
        np.linspace(-patch_thickness_m - bar_thickness_m, -patch_thickness_m, nb + 1)[:-1],
        np.linspace(-patch_thickness_m, 0.0, np_ + 1)[:-1],
        np.linspace(0.0, skin_thickness_m, ns + 1),
    ]
    kb = np.arange(nb)
    kp = nb + np.arange(np_)
    ks = nb + np_ + np.arange(ns)
    shape = (us.size, vs.size, ws.size)
    uc = 0.5 * (us[:-1] + us[1:])
    vc = 0.5 * (vs[:-1] + vs[1:])
    cu, cv = np.meshgrid(uc, vc, indexing="ij")
    cu, cv = cu.ravel(), cv.ravel()
    ij = np.stack(np.meshgrid(np.arange(uc.size), np.arange(vc.size), indexing="ij"), -1).reshape(-1, 2)

    cells, body, pid, bid, bid2 = [], [], [], [], []

    def add(mask, ks_, b, p, q, q2):
        sel = ij[mask]
        for k in ks_:
            cells.append(np.c_[sel, np.full(len(sel), k)])
            n = len(sel)
            body.append(np.full(n, b))
            pid.append(np.broadcast_to(p, (n,)).copy())
            bid.append(np.broadcast_to(q, (n,)).copy())
            bid2.append(np.broadcast_to(q2, (n,)).copy())

    add(np.ones(cu.size, bool), ks, SKIN, -1, -1, -1)
    owner = -np.ones(cu.size, dtype=np.int64)
    for i, inside in enumerate(patches):
        m = inside(cu, cv) & (owner < 0)
        owner[m] = i
    add(owner >= 0, kp, PATCH, owner[owner >= 0], -1, -1)
    bar_first = -np.ones(cu.size, dtype=np.int64)
    bar_second = -np.ones(cu.size, dtype=np.int64)
    for b, (p, inside) in enumerate(bars):
        m = inside(cu, cv) & (owner == p)
        second = m & (bar_first >= 0)
        bar_second[second] = b
        bar_first[m & (bar_first < 0)] = b
    has_bar = bar_first >= 0
    add(has_bar, kb, BAR, owner[has_bar], bar_first[has_bar], bar_second[has_bar])

    cells = np.concatenate(cells)
    body = np.concatenate(body)
    tets_cells = meshing.cell_tets(cells, shape)

    def rep(a):
        return np.repeat(np.concatenate(a) if isinstance(a, list) else a, 6)

    body, pid, bid, bid2 = rep(body), rep(pid), rep(bid), rep(bid2)
    gu, gv, gw = meshing.grid_nodes(us, vs, ws).T
    mapping = mapping or (lambda u, v, w: (u, v, w))
    nodes_all = np.stack(mapping(gu, gv, gw), axis=1)
    nodes, tets, old = meshing.compact(nodes_all, tets_cells)
    tets = orient_tets(nodes, tets)  # det Dm > 0, so boundary faces come out outward
    gu, gv, gw = gu[old], gv[old], gw[old]

    top = np.isclose(gw, skin_thickness_m)
    faces = meshing.boundary_faces(tets)
    surface_faces = faces[np.all(top[faces], axis=1)]

    skin_nodes = np.unique(tets[body == SKIN])
    is_skin = np.zeros(nodes.shape[0], bool)
    is_skin[skin_nodes] = True
    if fixed is None:
        fixed_mask = (
            np.isclose(gu, us[0]) | np.isclose(gu, us[-1]) | np.isclose(gv, vs[0]) | np.isclose(gv, vs[-1])
        ) & is_skin
    else:
        fixed_mask = fixed(gu, gv) & is_skin
    patch_nodes = [np.unique(tets[(pid == i) & (body != SKIN)]) for i in range(len(patches))]
    bottom = np.isclose(gw, ws[0])
    rod_nodes = []
    for i, inside in enumerate(rods):
        bar_nodes = (
            np.unique(tets[(pid == i) & (body == BAR)]) if np.any((pid == i) & (body == BAR)) else patch_nodes[i]
        )
        wmin = gw[bar_nodes].min()
        cand = bar_nodes[np.isclose(gw[bar_nodes], wmin) & inside(gu[bar_nodes], gv[bar_nodes])]
        if cand.size == 0:
            raise ValueError(f"rod footprint of actuator {i} contains no mesh node; refine the mesh")
        rod_nodes.append(cand)
    if push_dir is None:
        push_dir = []
        for r in rod_nodes:
            uc_, vc_ = gu[r].mean(), gv[r].mean()
            p0 = np.array(mapping(uc_, vc_, 0.0), float)
            p1 = np.array(mapping(uc_, vc_, 1e-3), float)
            push_dir.append((p1 - p0) / np.linalg.norm(p1 - p0))
    push_dir = np.asarray(push_dir, float)
    a = len(patches)
    platform = -np.ones(a, dtype=np.int64) if platform is None else np.asarray(platform, np.int64)
    platform_dir = np.array([[-1.0, 0, 0], [1.0, 0, 0]]) if platform_dir is None else np.asarray(platform_dir)
    if not joint_names:
        if a > len(PATCH_NAMES):
            raise ValueError(f"a scene of {a} patches needs its joint_names (the robot has {len(PATCH_NAMES)} patches)")
        joint_names = [*PATCH_NAMES[:a], *STEPPER_NAMES]
    bar_names = bar_names or [f"bar_{b + 1:02d}" for b in range(len(bars))]
    scene = Scene(
        nodes,
        tets,
        body,
        pid,
        bid,
        bid2,
        surface_faces,
        np.flatnonzero(fixed_mask),
        rod_nodes,
        patch_nodes,
        push_dir,
        platform,
        platform_dir,
        joint_names,
        bar_names,
        name=name,
        resolution_m=resolution_m,
        meta={"uvw": np.c_[gu, gv, gw], "bottom_nodes": np.flatnonzero(bottom), "skin_thickness_m": skin_thickness_m},
    )
    return scene


def square_scene(h_m=5e-3, layers=(2, 2, 2), bar_thickness_m=2e-3, rod_half_width_m=10e-3):
    """The paper's validation sample (§II.C) as a Scene, units metres.

    Skin 100 x 100 mm, 1 mm thick, four edges fixed; circular patch r = 35 mm,
    1.5 mm thick; two orthogonal jamming bars 60 x 20 mm ("bar_x" along x,
    "bar_y" along y) glued under the patch; one actuator pushing +z.  The rod
    holds the bars at their 20 x 20 mm crossing (Fig. 6b), so the push enters
    there only.  Bar thickness (2 mm) is not in the paper: an assumption.
    The in-plane grid spacing is h_m (<= 10 mm, lines kept on the bar edges).
    """
    if not 0 < h_m <= 10e-3:
        raise ValueError(f"h_m must lie in (0, 0.01] m, got {h_m}")
    must = [-0.03, -0.01, 0.01, 0.03]
    us = _grid_levels(-0.05, 0.05, h_m, must)
    vs = us.copy()
    r = 0.035
    patch = [lambda u, v: u * u + v * v <= r * r]
    bars = [
        (0, lambda u, v: (np.abs(u) <= 0.03) & (np.abs(v) <= 0.01)),
        (0, lambda u, v: (np.abs(v) <= 0.03) & (np.abs(u) <= 0.01)),
    ]
    hw = rod_half_width_m + 1e-9
    rods = [lambda u, v: (np.abs(u) <= hw) & (np.abs(v) <= hw)]
    return sheet_scene(
        us,
        vs,
        patch,
        bars,
        rods,
        1.0e-3,
        1.5e-3,
        bar_thickness_m,
        layers,
        push_dir=[[0.0, 0.0, 1.0]],
        name="square",
        resolution_m=h_m,
        joint_names=[PATCH_NAMES[0], *STEPPER_NAMES],
        bar_names=["bar_x", "bar_y"],
    )


def shoulder_like_scene(h_m=12e-3, layers=(2, 2, 1), bar_thickness_m=2e-3):
    """Shoulder-like stand-in: 27 patches (9 x 3, 6 mm gaps) on a curved 1.5 mm skin.

    Not the real shoulder (geometry/skin.py is): a half-cylinder-like sheet of
    radius 0.12 m, arc length 0.48 m by 0.24 m, curved like the shoulder cap,
    with one actuator per patch pushing along the outward normal, one jamming
    bar per patch along the arc, patches in columns 0-3 on the left platform,
    4 on the neck support, 5-8 on the right platform; skin held along its
    lower and upper edges.  Its purpose is sizing
    and benchmarking the solver at the real patch count.
    """
    radius = 0.12
    su, sv = 0.48, 0.24
    nu_, nv_ = 9, 3
    gap = 6e-3
    pu, pv = su / nu_, sv / nv_
    rw = 0.012  # rod mount half-width [m], the same on every mesh (grid lines on its edges)
    must_u = np.concatenate(
        [
            [
                -su / 2 + k * pu + gap / 2,
                -su / 2 + (k + 1) * pu - gap / 2,
                -su / 2 + (k + 0.5) * pu - rw,
                -su / 2 + (k + 0.5) * pu + rw,
            ]
            for k in range(nu_)
        ]
    )
    must_v = np.concatenate(
        [
            [
                -sv / 2 + k * pv + gap / 2,
                -sv / 2 + (k + 1) * pv - gap / 2,
                -sv / 2 + (k + 0.5) * pv - rw,
                -sv / 2 + (k + 0.5) * pv + rw,
            ]
            for k in range(nv_)
        ]
    )
    margin_v = 0.03
    us = _grid_levels(-su / 2 - 0.012, su / 2 + 0.012, h_m, must_u)
    vs = _grid_levels(-sv / 2 - margin_v, sv / 2 + margin_v, h_m, must_v)
    patches, bars, rods, platform = [], [], [], []
    for j in range(nv_):
        for i in range(nu_):
            u0, u1 = -su / 2 + i * pu + gap / 2, -su / 2 + (i + 1) * pu - gap / 2
            v0, v1 = -sv / 2 + j * pv + gap / 2, -sv / 2 + (j + 1) * pv - gap / 2
            uc, vc = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
            patches.append(lambda u, v, a=u0, b=u1, c=v0, d=v1: (u >= a) & (u <= b) & (v >= c) & (v <= d))
            bw = 0.5 * (v1 - v0) * 0.5
            bars.append(
                (
                    len(patches) - 1,
                    lambda u, v, a=u0, b=u1, c=vc, w=bw: (
                        (u >= a + 0.004) & (u <= b - 0.004) & (np.abs(v - c) <= w + 1e-9)
                    ),
                )
            )
            rods.append(lambda u, v, a=uc, c=vc, w=rw + 1e-9: (np.abs(u - a) <= w) & (np.abs(v - c) <= w))
            platform.append(0 if i < 4 else (-1 if i == 4 else 1))

    def mapping(u, v, w):
        phi = np.asarray(u) / radius
        rr = radius + np.asarray(w)
        return (rr * np.sin(phi), np.asarray(v) + 0.0 * phi, rr * np.cos(phi))

    # the skin is held along its lower and upper edges only (30 mm beyond the patches):
    # the platforms slide the patches sideways, which a skin held all round would shear

    def fixed(u, v):
        return np.isclose(v, vs[0]) | np.isclose(v, vs[-1])

    return sheet_scene(
        us,
        vs,
        patches,
        bars,
        rods,
        1.5e-3,
        1.5e-3,
        bar_thickness_m,
        layers,
        mapping=mapping,
        platform=platform,
        fixed=fixed,
        name="shoulder_like",
        resolution_m=h_m,
    )
