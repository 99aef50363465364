"""Shape error between an (aligned) scan and a target surface: Hausdorff and friends.

Distances are to the target's *triangles*, not its vertices: for a scan point ``p`` the
one-sided distance is ``d(p) = min_{x in S} ||p - x||`` over the target surface ``S``
(open3d ``RaycastingScene.compute_closest_points``, a BVH over the triangles). The
other direction, target -> scan, uses each target vertex's nearest scan point
(``scipy.spatial.cKDTree``): the scan is a cloud, so its "surface" is its points. The
symmetric Hausdorff distance is ``H = max(max_p d(p, S), max_v d(v, scan))``.

Both maxima are ruled by outliers (scan side) and holes or unscanned parts (target
side); the mean, RMS and 95th percentile are reported because they are not.

Per region: each scan point takes the label of the target vertex nearest to its closest
surface point (largest barycentric coordinate of the closest triangle).

Coordinates are shifted to the target's centroid before they go to the (float32) ray
casting scene, so that precision does not depend on where the body sits in the frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from ..geometry.skin import REGION_NAMES  # the skin's region vocabulary (RegionError.region)
from ..plotting import pyplot, save
from .io import check_mesh, check_points


class TargetSurface:
    """Closest-point queries against a fixed triangle mesh (built once, queried often)."""

    def __init__(self, vertices, faces):
        self.vertices, self.faces = check_mesh(vertices, faces)
        self.origin = self.vertices.mean(axis=0)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor((self.vertices - self.origin).astype(np.float32)),
            o3d.core.Tensor(self.faces.astype(np.uint32)),
        )

    def closest(self, points) -> dict:
        """Closest surface points of ``points`` (N, 3) [m].

        Returns a dict with ``distance`` (N,) [m], ``signed`` (N,) [m] (positive on the
        side the triangle normal points to: outside for an outward-oriented skin),
        ``points`` (N, 3) closest points, ``normal`` (N, 3) the closest triangle's unit
        normal, ``triangle`` (N,), ``barycentric`` (N, 3) the closest point's weights on that
        triangle's vertices, and ``vertex`` (N,) the nearest vertex of that triangle.
        """
        p = np.asarray(points, dtype=np.float64) - self.origin
        r = self.scene.compute_closest_points(o3d.core.Tensor.from_numpy(p.astype(np.float32)))
        q = r["points"].numpy().astype(np.float64)
        tri = r["primitive_ids"].numpy().astype(np.int64)
        uv = r["primitive_uvs"].numpy()
        normal = r["primitive_normals"].numpy().astype(np.float64)
        diff = p - q
        dist = np.linalg.norm(diff, axis=1)
        sign = np.where(np.einsum("ij,ij->i", diff, normal) < 0.0, -1.0, 1.0)
        # open3d: closest = (1 - u - v) v0 + u v1 + v v2.
        bary = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        vertex = self.faces[tri, np.argmax(bary, axis=1)]
        return {
            "distance": dist,
            "signed": dist * sign,
            "points": q + self.origin,
            "normal": normal,
            "triangle": tri,
            "barycentric": bary,
            "vertex": vertex,
        }


@dataclass
class ErrorStats:
    """Summary of non-negative distances [m]."""

    count: int
    mean_m: float
    rms_m: float
    p95_m: float
    max_m: float

    @classmethod
    def of(cls, d) -> ErrorStats:
        d = np.asarray(d, dtype=np.float64)
        if d.size == 0:
            return cls(0, float("nan"), float("nan"), float("nan"), float("nan"))
        return cls(
            int(d.size),
            float(d.mean()),
            float(np.sqrt(np.mean(d**2))),
            float(np.percentile(d, 95.0)),
            float(d.max()),
        )


@dataclass
class ErrorMetrics:
    """Errors of an aligned scan against a target surface."""

    scan_to_target: ErrorStats
    target_to_scan: ErrorStats
    hausdorff_m: float
    regions: dict  # region name -> ErrorStats of scan -> target distances ("all" included)
    distance_m: np.ndarray = field(repr=False)  # (N,) scan point -> surface
    signed_m: np.ndarray = field(repr=False)  # (N,) signed by the target's normals
    target_distance_m: np.ndarray = field(repr=False)  # (V,) target vertex -> nearest scan point
    point_region: np.ndarray | None = field(default=None, repr=False)  # (N,) index into region_order
    region_order: tuple = ()  # names of the region codes in point_region
    normal: np.ndarray | None = field(default=None, repr=False)  # (N, 3) target normal at the closest point


def region_labels(target_region, n_vertices: int, region_names=REGION_NAMES) -> np.ndarray:
    """Per-vertex region names as a string array from names or integer codes."""
    lab = np.asarray(target_region)
    if lab.shape != (n_vertices,):
        raise ValueError(f"target_region must have one label per target vertex ({n_vertices}), got shape {lab.shape}")
    if np.issubdtype(lab.dtype, np.integer):
        names = np.asarray(list(region_names) + ["unlabelled"])
        if lab.min() < -1 or lab.max() >= len(region_names):
            raise ValueError(f"target_region codes must be in [-1, {len(region_names)}) (-1 = unlabelled)")
        return names[np.where(lab < 0, len(region_names), lab)]
    return lab.astype(str)


def surface_errors(
    points,
    vertices=None,
    faces=None,
    target_region=None,
    *,
    surface: TargetSurface | None = None,
    region_names=REGION_NAMES,
    workers: int = 2,
    check: bool = True,
) -> ErrorMetrics:
    """Point-to-surface errors of ``points`` (N, 3) [m], already aligned, to the target.

    ``target_region``: per target vertex, region names (str) or codes into
    ``region_names`` (-1 = unlabelled). ``surface`` reuses a built :class:`TargetSurface`.
    ``check=False`` skips the input checks (points already validated).
    """
    p = check_points(points, "scan", min_points=1) if check else np.asarray(points, dtype=np.float64)
    surface = surface or TargetSurface(vertices, faces)
    c = surface.closest(p)
    d = c["distance"]
    tree = cKDTree(p, balanced_tree=False, compact_nodes=False)  # 2x faster build, same answers
    d_target, _ = tree.query(surface.vertices, k=1, workers=workers)
    s2t, t2s = ErrorStats.of(d), ErrorStats.of(d_target)
    regions = {"all": s2t}
    point_region = None
    order: tuple[str, ...] = ()
    if target_region is not None:
        labels = region_labels(target_region, len(surface.vertices), region_names)
        # Integer codes: comparing 200k strings per region would cost more than the stats.
        order = tuple(dict.fromkeys(list(region_names) + sorted(set(labels) - set(region_names))))
        code_of_vertex = np.searchsorted(np.asarray(sorted(order)), labels)
        to_order = np.asarray([order.index(n) for n in sorted(order)])
        point_region = to_order[code_of_vertex][c["vertex"]]
        for k, name in enumerate(order):
            mask = point_region == k
            if mask.any():
                regions[name] = ErrorStats.of(d[mask])
    return ErrorMetrics(
        scan_to_target=s2t,
        target_to_scan=t2s,
        hausdorff_m=max(s2t.max_m, t2s.max_m),
        regions=regions,
        distance_m=d,
        signed_m=c["signed"],
        target_distance_m=d_target,
        point_region=point_region,
        region_order=order,
        normal=c["normal"],
    )


def error_colors(distance_m, vmax_m: float | None = None, cmap: str = "jet") -> np.ndarray:
    """``(N, 3)`` uint8 colours for distances, 0 -> blue, ``vmax_m`` (default: the 99th
    percentile) and above -> red, as in the paper's Fig. 7 error maps."""
    from matplotlib import colormaps

    d = np.asarray(distance_m, dtype=np.float64)
    vmax = vmax_m if vmax_m else (float(np.percentile(d, 99.0)) if d.size else 1.0)
    vmax = vmax if vmax > 0 else 1.0
    rgba = colormaps[cmap](np.clip(d / vmax, 0.0, 1.0))
    return (rgba[:, :3] * 255.0 + 0.5).astype(np.uint8)


#: (elevation, azimuth) [deg] of the heat-map panels, REP 103 frame (x forward, z up).
HEATMAP_VIEWS = {"front": (10, 0), "left": (10, 90), "back": (10, 180), "top": (80, 0)}


def save_heatmap(
    path,
    points,
    distance_m,
    *,
    vmax_m: float | None = None,
    title: str = "",
    views: dict = HEATMAP_VIEWS,
    normals=None,
    max_points: int = 40000,
    seed: int = 0,
) -> str:
    """Write an error heat-map PNG: the cloud from a few views, coloured by distance [mm].

    With ``normals`` (N, 3) (outward), each view draws only the points facing it, so the
    far side does not shine through. Large clouds are randomly thinned to ``max_points``
    for plotting only.
    """
    from matplotlib import colormaps
    from matplotlib.colors import Normalize

    plt = pyplot()

    p = np.asarray(points, dtype=float)
    d = np.asarray(distance_m, dtype=float)
    if len(p) != len(d):
        raise ValueError(f"points ({len(p)}) and distances ({len(d)}) differ in length")
    nrm = None if normals is None else np.asarray(normals, dtype=float)
    if len(p) > max_points:
        idx = np.random.default_rng(seed).choice(len(p), max_points, replace=False)
        p, d = p[idx], d[idx]
        nrm = None if nrm is None else nrm[idx]
    vmax = vmax_m if vmax_m else max(float(np.percentile(d, 99.0)), 1e-6)
    norm = Normalize(0.0, vmax * 1e3)
    fig = plt.figure(figsize=(3.2 * len(views) + 1.2, 3.8))
    centre = 0.5 * (p.max(axis=0) + p.min(axis=0))
    half = 0.5 * float(np.max(p.max(axis=0) - p.min(axis=0)))
    for k, (name, (elev, azim)) in enumerate(views.items()):
        ax = fig.add_subplot(1, len(views), k + 1, projection="3d")
        show = slice(None)
        if nrm is not None:
            e, a = np.radians(elev), np.radians(azim)
            towards_camera = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
            show = nrm @ towards_camera > 0.0
        ax.scatter(*p[show].T, c=d[show] * 1e3, cmap="jet", norm=norm, s=0.5, linewidths=0)
        ax.view_init(elev=elev, azim=azim)
        for setlim, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setlim(c - half, c + half)
        ax.set_box_aspect((1, 1, 1), zoom=1.35)  # 3D axes keep a wide margin otherwise
        ax.set_axis_off()
        ax.set_title(name)
    fig.colorbar(
        plt.cm.ScalarMappable(norm=norm, cmap=colormaps["jet"]),
        cax=fig.add_axes((0.92, 0.15, 0.012, 0.65)),
        label="distance to target [mm]",
    )
    fig.subplots_adjust(left=0.0, right=0.9, bottom=0.0, top=0.88, wspace=0.0)
    if title:
        fig.suptitle(title)
    return save(fig, path, dpi=90, tight=False)
