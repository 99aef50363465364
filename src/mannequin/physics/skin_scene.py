"""Scene of the real shoulder: geometry.skin.Skin + geometry.robot.RobotDescription -> Scene.

Layers are built by offsetting the outer skin surface inward along its vertex
normals (the construction of ``geometry.skin.tet_layer``), with
``geometry.skin.prism_tets`` splitting every prism conformingly:

* skin: depth 0 .. 1.5 mm, ``skin_layers`` elements through the thickness.  One
  is the predictor's standard: on the coarse skin, one and two layers give the same
  surface to 0.02 mm median and the same Hausdorff distance to the reference (two
  layers on the standard skin) to 0.2 mm, at 0.67 of the elements and under half the
  time per solve (``make bench`` physics_fidelity_skin.csv: the knob is swept there);
  the reference keeps two;
* patch p: depth 1.5 .. 3.0 mm under the skin faces labelled p (``skin.face_patch``;
  the 6 mm gap strips, -1, separate the patches);
* jamming bars: depth 3.0 .. 3.0 + bar_thickness_m under the patch faces that
  the bar's rectangle (length x width along its direction, centred where the
  actuator rod meets the patch) overlaps; each cell carries the fraction of its
  face the rectangle covers (``Scene.bar_cover``, from ``_BAR_SAMPLES``
  sub-triangles per face), so a bar's stiffness does not jump with the mesh: a
  face-centroid rule gave 0.54-2.16 of the nominal bar area on the coarse skin and
  moved a bar's area by up to 40% between coarse and standard.  Two bars crossing
  share cells.

Load path (DESIGN.md §5): actuator i pushes on the innermost bar nodes within
``rod_radius_m`` of its rod end, along its direction; its platform's stepper
slides it along the stepper axis.  The skin's open border (neck top, arm ends,
waist) is free by default: the skin is a sleeve carried by the patches it is
glued to (an assumption, the paper does not describe the border; holding it,
``hold_border=True``, squeezes the thin skin between a fixed rim and patches
that reach the rim and inverts elements there).
Joint positions are measured from the robot's rest positions (the rest skin is
the shape at ``robot.rest_positions``).
"""

from __future__ import annotations

import numpy as np

from .scene import BAR, PATCH, SKIN, Scene

#: sub-triangles per face edge for the bar cover: k^2 equal-area cells, whose centroids
#: are tested against the rectangle (error at most 1/k of a face that the border crosses)
_BAR_SAMPLES = 8


def rectangle_cover(triangles_m, centre_m, along, across, length_m, width_m, k=_BAR_SAMPLES):
    """Fraction (F,) of each triangle (F, 3, 3) [m] inside a rectangle, by k^2 equal sub-triangles.

    The rectangle is length_m x width_m, centred at centre_m, with orthonormal axes
    ``along`` and ``across``; points are projected on its plane, and only points
    within half its length of that plane count (a patch that wraps around a
    shoulder would otherwise project its far side into the rectangle: 2x the bar
    area on patches 13 and 25).  A uniform k x k subdivision of a triangle has k^2
    sub-triangles of equal area, so the share of their centroids inside is the
    covered area fraction to within the sub-triangles that the rectangle's border
    crosses.
    """
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    up = (i + j) <= k - 1  # upward sub-triangles: centroid (i + 1/3, j + 1/3) / k
    down = (i + j) <= k - 2  # downward ones: (i + 2/3, j + 2/3) / k
    a = np.r_[i[up] + 1 / 3, i[down] + 2 / 3] / k
    b = np.r_[j[up] + 1 / 3, j[down] + 2 / 3] / k
    bary = np.c_[1 - a - b, a, b]  # (k^2, 3)
    pts = np.einsum("sk,fkd->fsd", bary, np.asarray(triangles_m, float)) - np.asarray(centre_m, float)
    along, across = np.asarray(along, float), np.asarray(across, float)
    inside = (
        (np.abs(pts @ along) <= 0.5 * length_m)
        & (np.abs(pts @ across) <= 0.5 * width_m)
        & (np.abs(pts @ np.cross(along, across)) <= 0.5 * length_m)
    )
    return inside.mean(axis=1)


def add_bar_cover(bar1, bar2, cover1, cover2, b, cover):
    """Record bar ``b``'s cover (F,) of the faces in the (first, second) bar slots, in place:
    a face takes a bar in its first free slot (two bars may cross on a face)."""
    inside = cover > 0
    second = inside & (bar1 >= 0)
    bar2[second], cover2[second] = b, cover[second]
    first = inside & (bar1 < 0)
    bar1[first], cover1[first] = b, cover[first]


def bar_footprints(vertices, faces, face_patch, normal, robot):
    """Where the robot's bars lie on a skin mesh.

    face_patch (F,): the design patch of each face (-1 in a gap); normal (n, 3): vertex
    normals.  Each actuator's rod meets its patch at the centroid of the patch face nearest
    to its rod end; each bar's rectangle (length x width along its direction projected on
    the surface there) covers its patch's faces by ``rectangle_cover``.  Returns (centre
    (A, 3) [m], bar1, bar2 (F,) bar index or -1, cover1, cover2 (F,) covered fractions,
    bar_dir (B, 3) unit directions on the surface).  ValueError if a patch has no faces.
    """
    v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
    centroid = v[f].mean(axis=1)
    patch_index = {a.name: a.patch for a in robot.actuators}
    act_of_patch = {a.patch: i for i, a in enumerate(robot.actuators)}
    centre = np.zeros((len(robot.actuators), 3))
    for i, a in enumerate(robot.actuators):
        on = np.flatnonzero(face_patch == a.patch)
        if on.size == 0:
            raise ValueError(f"patch {a.patch} of {a.name} has no faces on this skin resolution")
        centre[i] = centroid[on[np.argmin(np.linalg.norm(centroid[on] - a.rod_end_m, axis=1))]]
    nf = len(f)
    bar1, bar2 = -np.ones(nf, np.int64), -np.ones(nf, np.int64)
    cover1, cover2 = np.zeros(nf), np.zeros(nf)
    bar_dir = np.zeros((len(robot.bars), 3))
    for b, bar in enumerate(robot.bars):
        p = patch_index[bar.patch] if bar.patch in patch_index else int(bar.patch)
        c = centre[act_of_patch[p]]
        nrm = normal[f[np.argmin(np.linalg.norm(centroid - c, axis=1))]].mean(axis=0)
        nrm /= np.linalg.norm(nrm)
        d = np.asarray(bar.direction, float)
        d = d - (d @ nrm) * nrm
        bar_dir[b] = d = d / np.linalg.norm(d)
        on = np.flatnonzero(face_patch == p)
        cover = np.zeros(nf)
        cover[on] = rectangle_cover(v[f[on]], c, d, np.cross(nrm, d), bar.length_m, bar.width_m)
        add_bar_cover(bar1, bar2, cover1, cover2, b, cover)
    return centre, bar1, bar2, cover1, cover2, bar_dir


def scene_from_skin(
    skin,
    robot,
    skin_layers=1,
    patch_layers=1,
    bar_layers=1,
    patch_thickness_m=1.5e-3,
    bar_thickness_m=2e-3,
    rod_radius_m=0.012,
    hold_border=False,
):
    """Scene of the robot's skin, patches and bars; see the module docstring.

    skin_layers, patch_layers, bar_layers: elements through each layer's thickness (>= 1).
    """
    from mannequin.geometry.skin import boundary_vertices, prism_tets, vertex_normals

    for name, k in (("skin_layers", skin_layers), ("patch_layers", patch_layers), ("bar_layers", bar_layers)):
        if int(k) != k or k < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {k!r}")
    v = np.asarray(skin.vertices, float)
    f = np.asarray(skin.faces, np.int64)
    n = len(v)
    patch_v = np.asarray(skin.patch, np.int64)
    if patch_v.max() < 0:
        raise ValueError("skin has no patches (run `mannequin design` first)")
    t_skin = float(robot.skin_thickness_m)
    normal = vertex_normals(v, f)

    depths = list(np.linspace(0.0, t_skin, skin_layers + 1))
    d_patch = list(np.linspace(t_skin, t_skin + patch_thickness_m, patch_layers + 1))[1:]
    d_bar = list(np.linspace(t_skin + patch_thickness_m, t_skin + patch_thickness_m + bar_thickness_m, bar_layers + 1))[
        1:
    ]
    levels = depths + d_patch + d_bar
    kind = [SKIN] * skin_layers + [PATCH] * patch_layers + [BAR] * bar_layers  # layer l -> body

    # the skin's own face labels: patch faces, -1 for the gap strips between them
    face_patch = np.asarray(skin.face_patch, np.int64)
    bar_names = [b.name for b in robot.bars]
    act_of_patch = {a.patch: i for i, a in enumerate(robot.actuators)}
    centre, bar1, bar2, cover1, cover2, _ = bar_footprints(v, f, face_patch, normal, robot)

    # nodes per (level, vertex), created where a layer needs them
    layer_faces = []
    for k in kind:
        if k == SKIN:
            layer_faces.append(np.arange(len(f)))
        elif k == PATCH:
            layer_faces.append(np.flatnonzero(face_patch >= 0))
        else:
            layer_faces.append(np.flatnonzero(bar1 >= 0))
    need = np.zeros((len(levels), n), bool)
    for l, fl in enumerate(layer_faces):
        need[l, f[fl].ravel()] = True
        need[l + 1, f[fl].ravel()] = True
    idx = -np.ones((len(levels), n), np.int64)
    idx[need] = np.arange(int(need.sum()))
    lv, vv = np.nonzero(need)
    nodes = np.empty((int(need.sum()), 3))
    nodes[idx[lv, vv]] = v[vv] - np.asarray(levels)[lv, None] * normal[vv]

    tets, body, pid, bid, bid2, cov, cov2 = [], [], [], [], [], [], []
    for l, fl in enumerate(layer_faces):
        if fl.size == 0:
            continue
        pt = prism_tets(f[fl], n)  # (3 F, 4): vertex a < n on level l, a >= n on level l + 1
        rep = np.tile(fl, 3)
        top = pt < n
        tets.append(np.where(top, idx[l][np.where(top, pt, 0)], idx[l + 1][np.where(top, 0, pt - n)]))
        body.append(np.full(len(pt), kind[l]))
        pid.append(face_patch[rep] if kind[l] != SKIN else np.full(len(pt), -1))
        bid.append(bar1[rep] if kind[l] == BAR else np.full(len(pt), -1))
        bid2.append(bar2[rep] if kind[l] == BAR else np.full(len(pt), -1))
        cov.append(cover1[rep] if kind[l] == BAR else np.zeros(len(pt)))
        cov2.append(cover2[rep] if kind[l] == BAR else np.zeros(len(pt)))
    tets = np.concatenate(tets)
    body, pid = np.concatenate(body), np.concatenate(pid)
    bid, bid2 = np.concatenate(bid), np.concatenate(bid2)
    from .neohookean import orient_tets

    tets = orient_tets(nodes, tets)

    if hold_border:
        border = boundary_vertices(f)
        fixed = idx[: skin_layers + 1][:, border].ravel()
        fixed = fixed[fixed >= 0]
    else:
        fixed = np.array([], np.int64)
    patch_nodes = [np.unique(tets[(pid == a.patch) & (body != SKIN)]) for a in robot.actuators]
    deepest = len(levels) - 1
    rod_nodes = []
    for i, a in enumerate(robot.actuators):
        cand = np.array([], np.int64)
        for l in range(deepest, skin_layers, -1):  # innermost existing level of this patch
            verts = np.flatnonzero((idx[l] >= 0) & (patch_v == a.patch))
            if verts.size:
                dist = np.linalg.norm(v[verts] - centre[i], axis=1)
                pick = verts[dist <= rod_radius_m]
                if pick.size < 3:
                    pick = verts[np.argsort(dist)[:3]]
                cand = idx[l][pick]
                break
        if cand.size == 0:
            raise ValueError(f"no rod nodes for {a.name}")
        rod_nodes.append(cand)
    steppers = {s.name: j for j, s in enumerate(robot.steppers)}
    platform = np.array([steppers.get(a.platform, -1) for a in robot.actuators], np.int64)
    platform_dir = np.array([np.asarray(s.axis, float) / np.linalg.norm(s.axis) for s in robot.steppers])
    push = np.array([np.asarray(a.direction, float) / np.linalg.norm(a.direction) for a in robot.actuators])
    surface_faces = idx[0][f]
    surface_patch = np.full(n, -1, np.int64)
    over = np.unique(f[face_patch >= 0])
    to_act = np.full(patch_v.max() + 2, -1, np.int64)
    for p_, i in act_of_patch.items():
        to_act[p_] = i
    surface_patch[over] = to_act[patch_v[over]]  # actuator index of the patch under each vertex
    sp_local = surface_patch[np.argsort(idx[0])]  # surface nodes are idx[0] (sorted ascending)
    scene = Scene(
        nodes,
        tets,
        body,
        pid,
        bid,
        bid2,
        surface_faces,
        fixed,
        rod_nodes,
        patch_nodes,
        push,
        platform,
        platform_dir,
        list(robot.joint_names),
        bar_names,
        name=f"skin_{skin.resolution}",
        resolution_m=float(np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1))),
        surface_patch=sp_local,
        bar_cover=np.concatenate(cov),
        bar_cover2=np.concatenate(cov2),
        meta={
            "skin_thickness_m": t_skin,
            "joint_rest": np.asarray(robot.rest_positions, float),
            "surface_region": np.asarray(getattr(skin, "region", np.full(n, -1)), np.int64),
            "lower_limits": robot.lower_limits,
            "upper_limits": robot.upper_limits,
        },
    )
    return scene
