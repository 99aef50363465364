"""The robot as the planner sees it: skin = f(joints, jamming), its linear response, its limits.

The planner needs, from the physics predictor (``mannequin.physics.predictor.Predictor``):

* the linear response of the outer skin surface, x = b + A q, with A (n, 3, J) [m/m] and
  b (n, 3) [m] for the J = 29 joints (27 strokes, 2 platform positions);
* a higher-fidelity prediction x = f(q, p) (FEM), p the bar pressures [Pa];
* where the predictor is the shell: its skin state at (q, p) at a shell level and the tangent
  dx/dq there (the shell linearised at that state); the converged levels follow the sequence
  of calls as the robot follows its commands;
* the box limits lower <= q <= upper [m] and the pressure range [Pa];
* per skin vertex: the patch under it (-1 in a gap) and its body region; per actuator
  its push direction t_i, its platform and the platforms' directions (for the paper's
  per-patch method, eq. 11).

:class:`ShapeModel` holds exactly that, so the planner is independent of how the
predictor is built (stand-in scene, real shoulder skin, a test's synthetic model).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

N_ACTUATORS = 27
#: predictor levels that have a shell state to linearise (``ShapeModel.tangent``)
SHELL_LEVELS = ("fem_pass", "coupled", "reference")


@dataclass
class ShapeModel:
    """Skin of the robot as a function of joint positions q (J,) [m] and bar pressures p (B,) [Pa].

    ``A`` (n, 3, J), ``b`` (n, 3): the linear response x = b + A q. ``predict``: (q, p) -> (n, 3)
    skin vertices at higher fidelity, or None when only the linear model exists. ``tangent``:
    (q, p) -> (x (n, 3) [m], dx/dq (n, 3, J) [m/m]) of the shell's state at level
    ``tangent_fidelity`` (coupled and reference continue from the nearest state reached
    before), or None;
    ``tangent(q, p, jacobian=False)`` gives (x, None) for the cost of the solve alone.
    Both raise RuntimeError where the predictor reaches no equilibrium.
    """

    joint_names: tuple
    bar_names: tuple
    lower_m: np.ndarray
    upper_m: np.ndarray
    A: np.ndarray
    b: np.ndarray
    faces: np.ndarray
    predict: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    fidelity: str = "linear"
    pressure_min_pa: float = -80000.0
    pressure_max_pa: float = 0.0
    region: np.ndarray | None = None  # (n,) region name per skin vertex
    patch_of_vertex: np.ndarray | None = None  # (n,) patch index, -1 = gap / rim
    push_dir: np.ndarray | None = None  # (27, 3) unit push directions
    platform_of_actuator: np.ndarray | None = None  # (27,) 0 left, 1 right, -1 fixed (neck)
    platform_dir: np.ndarray | None = None  # (2, 3) unit directions of positive platform motion
    bar_patch: np.ndarray | None = None  # (B,) patch index of each bar, -1 = none (None: from the bar names)
    tangent: Callable[..., tuple[np.ndarray, Any]] | None = None  # (x, dx/dq or None)
    tangent_fidelity: str = ""
    name: str = "robot"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        J = len(self.joint_names)
        self.lower_m = np.asarray(self.lower_m, float).reshape(J)
        self.upper_m = np.asarray(self.upper_m, float).reshape(J)
        if np.any(self.lower_m > self.upper_m):
            raise ValueError("joint lower limits above upper limits")
        self.A = np.asarray(self.A, float)
        if self.A.ndim == 2:  # (3n, J) rows (vertex, xyz), as the predictor returns it
            self.A = self.A.reshape(-1, 3, J)
        self.b = np.asarray(self.b, float).reshape(-1, 3)
        if self.A.shape != (len(self.b), 3, J):
            raise ValueError(f"linear response A {self.A.shape} does not match b {self.b.shape} and {J} joints")
        self.faces = np.asarray(self.faces, np.int64)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_vertices(self) -> int:
        return len(self.b)

    def linear(self, q) -> np.ndarray:
        """Skin vertices (n, 3) [m] of the linear model at q (J,)."""
        return self.b + self.A @ np.asarray(q, float)

    def clip(self, q) -> np.ndarray:
        return np.clip(np.asarray(q, float), self.lower_m, self.upper_m)

    def check_joints(self, q) -> np.ndarray:
        """q as (J,) floats inside the limits; ValueError naming the joint otherwise."""
        q = np.asarray(q, float).reshape(-1)
        if q.shape != (self.n_joints,):
            raise ValueError(f"expected {self.n_joints} joint positions, got {q.size}")
        bad = [
            f"{n}={v:.4g} m"
            for n, v, lo, hi in zip(self.joint_names, q, self.lower_m, self.upper_m)
            if not (np.isfinite(v) and lo - 1e-12 <= v <= hi + 1e-12)
        ]
        if bad:
            raise ValueError(f"joint positions outside the limits: {', '.join(bad)}")
        return q

    def check_pressures(self, p) -> np.ndarray:
        p = np.asarray(p, float).reshape(-1)
        if p.shape != (len(self.bar_names),):
            raise ValueError(f"expected {len(self.bar_names)} bar pressures, got {p.size}")
        if (
            not np.all(np.isfinite(p))
            or np.any(p < self.pressure_min_pa - 1e-9)
            or np.any(p > self.pressure_max_pa + 1e-9)
        ):
            raise ValueError(f"bar pressures must lie in [{self.pressure_min_pa}, {self.pressure_max_pa}] Pa")
        return p


def _surface_regions(scene) -> np.ndarray | None:
    """Region name per surface vertex of a physics scene, when the scene carries them."""
    meta = getattr(scene, "meta", {}) or {}
    for key in ("surface_region", "region"):
        lab = meta.get(key)
        if lab is not None and len(lab) == len(scene.surface_nodes):
            lab = np.asarray(lab)
            if np.issubdtype(lab.dtype, np.integer):
                from mannequin.registration.metrics import REGION_NAMES

                names = np.asarray(list(REGION_NAMES) + ["unlabelled"])
                return names[np.where(lab < 0, len(REGION_NAMES), lab)]
            return lab.astype(str)
    return None


def _bar_patches(scene) -> np.ndarray | None:
    """Patch index of every bar of a physics scene: the patch of most of the cells (shell faces,
    or tets) the bar covers, -1 for a bar on none; None when the scene does not say."""
    pairs = [
        ("bar_of_face", "face_patch"),
        ("bar_of_face2", "face_patch"),
        ("bar_of_tet", "patch_of_tet"),
        ("bar_of_tet2", "patch_of_tet"),
    ]
    nb = len(getattr(scene, "bar_names", ()) or ())
    votes = np.zeros((nb, int(getattr(scene, "n_actuators", 0)) + 1))
    found = False
    for bar_key, patch_key in pairs:
        bar, patch = getattr(scene, bar_key, None), getattr(scene, patch_key, None)
        if bar is None or patch is None or len(bar) != len(patch):
            continue
        bar, patch = np.asarray(bar, int), np.asarray(patch, int)
        ok = (bar >= 0) & (patch >= 0) & (patch < votes.shape[1] - 1)
        np.add.at(votes, (bar[ok], patch[ok]), 1.0)
        found = True
    if not found or nb == 0:
        return None
    out = np.argmax(votes, axis=1)
    out[votes.max(axis=1) == 0] = -1
    return out


def shell_tangent(predictor, q, pressure_pa, fidelity: str, follow: bool = False, jacobian: bool = True):
    """(x (n, 3) [m], dx/dq (n, 3, J) [m/m] or None without ``jacobian``) of the shell's state
    at joints q and pressures at ``fidelity`` (``Predictor.tangent_response``; ``follow``: from
    the nearest converged state before). RuntimeError where the predictor reaches no
    equilibrium or the tangent is not finite."""
    if jacobian:
        A_t, pred = predictor.tangent_response(q, pressure_pa, fidelity=fidelity, follow=follow)
        A_t = np.asarray(A_t, float).reshape(-1, 3, len(predictor.joint_names))
    else:
        A_t, pred = None, predictor.predict(q, pressure_pa, fidelity=fidelity, follow=follow)
    if not pred.converged:
        raise RuntimeError(f"predictor ({fidelity}) did not reach an equilibrium: {pred.reason}")
    if not (np.all(np.isfinite(pred.skin_vertices)) and (A_t is None or np.all(np.isfinite(A_t)))):
        raise RuntimeError(f"the shell tangent ({fidelity}) is not finite")
    return pred.skin_vertices, A_t


def from_predictor(predictor, fidelity: str = "fem_pass", tangent_fidelity: str = "fem_pass") -> ShapeModel:
    """ShapeModel of a ``mannequin.physics.predictor.Predictor`` (its standard mesh).

    ``fidelity`` is the level used to refine plans ('laplacian' | 'fem_pass' | 'coupled' |
    'reference'); the linear response is the predictor's plain-Laplacian one. On the shell
    model, ``tangent`` is ``Predictor.tangent_response`` at ``tangent_fidelity`` (``SHELL_LEVELS``;
    coupled and reference follow: each solve continues from the nearest converged state before).
    """
    sc = predictor.scene
    J = len(predictor.joint_names)
    p = predictor.params
    a = sc.n_actuators
    meta = getattr(sc, "meta", {}) or {}
    if meta.get("lower_limits") is not None and meta.get("upper_limits") is not None:
        lower, upper = np.asarray(meta["lower_limits"], float), np.asarray(meta["upper_limits"], float)
    else:
        lower = np.r_[np.full(a, p["stroke_min_m"]), np.full(J - a, p["platform_min_m"])]
        upper = np.r_[np.full(a, p["stroke_max_m"]), np.full(J - a, p["platform_max_m"])]
    A, b = predictor.linear_response()

    def predict(q, pressure):
        pred = predictor.predict(q, pressure, fidelity=fidelity)
        if not np.all(np.isfinite(pred.skin_vertices)):
            raise RuntimeError(f"predictor ({fidelity}) returned non-finite positions: {pred.reason}")
        if not pred.converged:
            raise RuntimeError(f"predictor ({fidelity}) did not reach an equilibrium: {pred.reason}")
        return pred.skin_vertices

    def tangent(q, pressure, jacobian=True):
        return shell_tangent(predictor, q, pressure, tangent_fidelity, follow=True, jacobian=jacobian)

    if tangent_fidelity not in SHELL_LEVELS:
        raise ValueError(f"tangent_fidelity must be one of {SHELL_LEVELS}, got {tangent_fidelity!r}")
    shell = bool(getattr(predictor, "shell", False))

    return ShapeModel(
        joint_names=tuple(predictor.joint_names),
        bar_names=tuple(predictor.bar_names),
        lower_m=lower,
        upper_m=upper,
        A=A,
        b=b,
        faces=sc.surface_faces_local,
        predict=predict,
        fidelity=fidelity,
        pressure_min_pa=float(p["pressure_min_pa"]),
        pressure_max_pa=float(p["pressure_max_pa"]),
        region=_surface_regions(sc),
        patch_of_vertex=np.asarray(sc.surface_patch),
        push_dir=np.asarray(sc.push_dir),
        platform_of_actuator=np.asarray(sc.platform),
        platform_dir=np.asarray(sc.platform_dir),
        bar_patch=_bar_patches(sc),
        tangent=tangent if shell else None,
        tangent_fidelity=tangent_fidelity if shell else "",
        name=getattr(sc, "name", "robot"),
        meta={"predictor": predictor},
    )


class PlanCancelled(Exception):
    """A plan stopped on request, between two skin predictions (not a RuntimeError: the
    planner skips predictions that raise those, and must not skip this)."""


def watched(model: ShapeModel, should_stop: Callable[[], bool], on_prediction: Callable[[int], None] | None = None):
    """``model`` whose every prediction (``predict`` and ``tangent``) first asks ``should_stop()``
    (True: raises :class:`PlanCancelled`) and then reports how many it has made to ``on_prediction``: a
    plan on it can be cancelled and followed without the planner knowing. The cancel waits
    for the prediction under way (milliseconds at the Laplacian level, seconds above)."""
    made = 0

    def watch(inner):
        if inner is None:
            return None

        def call(q, p, **kwargs):
            nonlocal made
            if should_stop():
                raise PlanCancelled(f"cancelled after {made} predictions")
            out = inner(q, p, **kwargs)
            made += 1
            if on_prediction is not None:
                on_prediction(made)
            return out

        return call

    return replace(model, predict=watch(model.predict), tangent=watch(model.tangent))


def robot_model(
    params: dict | None = None, fidelity: str = "fem_pass", tangent_fidelity: str = "fem_pass"
) -> ShapeModel:
    """The robot's ShapeModel: the real shoulder skin when geometry provides it, else the
    predictor's configured scene. Raises RuntimeError saying what is missing."""
    try:
        from mannequin.physics.predictor import Predictor
    except ImportError as exc:  # pragma: no cover - depends on the physics package landing
        raise RuntimeError(f"physics predictor not available: {exc}") from exc
    from mannequin.config import node_parameters

    cfg = {}
    try:
        cfg = node_parameters("deformation_predictor.yaml", "deformation_predictor")
    except (FileNotFoundError, ValueError):
        pass
    merged = {**cfg, **(params or {})}
    from mannequin.physics import predictor as pm

    known = {k: v for k, v in merged.items() if k in pm.DEFAULTS}
    try:
        pred = Predictor.from_params(known)  # 'skin' = the real shoulder skin (geometry.skin), else a stand-in
    except (ImportError, ValueError) as exc:
        raise RuntimeError(
            f"predictor scene {known.get('scene', pm.DEFAULTS['scene'])!r} not available: {exc}"
        ) from exc
    return from_predictor(pred, fidelity, tangent_fidelity)


@functools.lru_cache(maxsize=4)
def cached_robot_model(
    scene: str | None = "skin", fidelity: str = "fem_pass", tangent_fidelity: str = "fem_pass"
) -> ShapeModel:
    """``robot_model({"scene": scene}, fidelity, tangent_fidelity)`` (``scene`` None: the
    configured scene), built once per process and shared: a sweep's worker builds it at its
    first body and plans the others with it. Callers must not change it."""
    return robot_model({"scene": scene} if scene is not None else None, fidelity, tangent_fidelity)
