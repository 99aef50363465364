"""The simulated robot's skin, for the mock scanner.

An achieved error measured in simulation is only honest if the robot that is scanned is
not the planner's own model. So the simulated robot is the physics predictor at a high
fidelity (``reference`` by default: tight tolerances, glued layers solved together) on a
copy of the robot's scene with perturbed, configurable parameters:

* mount poses: each actuator's push direction tilted by a random angle
  ~ N(0, ``push_dir_sigma_rad``) about a random axis perpendicular to it;
* backlash: each joint's real position differs from the commanded/measured one by a fixed
  random offset, uniform in ``[-backlash_m, backlash_m]`` (clipped to the joint limits);
* materials: the Lamé ratio lambda/mu of the silicones scaled by ``lambda_over_mu_scale``.

All perturbations are seeded, so a trial is repeatable.
"""
from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Perturbation:
    """How the simulated robot differs from the planner's model (SI units)."""

    push_dir_sigma_rad: float = np.deg2rad(2.0)
    backlash_m: float = 2.0e-4
    lambda_over_mu_scale: float = 1.3
    seed: int = 7

    def __post_init__(self):
        for name in ("push_dir_sigma_rad", "backlash_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (np.isfinite(self.lambda_over_mu_scale) and self.lambda_over_mu_scale > 0):
            raise ValueError(f"lambda_over_mu_scale must be > 0, got {self.lambda_over_mu_scale}")


def tilt_directions(directions: np.ndarray, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors ``directions`` (A, 3) each rotated by an angle ~ N(0, sigma) about a
    random axis perpendicular to it (so the tilt angle is exactly that angle)."""
    d = np.asarray(directions, float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    axis = np.cross(d, rng.normal(size=d.shape))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.normal(0.0, sigma_rad, len(d)) if sigma_rad > 0 else np.zeros(len(d))
    return Rotation.from_rotvec(axis * angle[:, None]).apply(d)


class SimulatedSkin:
    """Skin shape of the simulated robot for given true joint positions and bar pressures.

    ``predictor_params``: the deformation predictor's parameters (flat names, as in
    config/deformation_predictor.yaml); the scene is built from them, then perturbed.
    ``fidelity``: predictor level used for the simulated robot.
    """

    def __init__(self, predictor_params: dict | None = None, perturbation: Perturbation | None = None,
                 fidelity: str = "reference") -> None:
        from mannequin.physics.predictor import DEFAULTS, FIDELITIES, Predictor

        if fidelity not in FIDELITIES:
            raise ValueError(f"unknown fidelity {fidelity!r}: expected one of {FIDELITIES}")
        self.fidelity = fidelity
        self.perturbation = perturbation or Perturbation()
        params = {k: v for k, v in (predictor_params or {}).items() if k in DEFAULTS}
        base = Predictor.from_params(params)
        rng = np.random.default_rng(self.perturbation.seed)
        scene = dataclasses.replace(
            base.scene, push_dir=tilt_directions(base.scene.push_dir, self.perturbation.push_dir_sigma_rad, rng))
        scene.meta = dict(base.scene.meta)
        params = dict(base.params)
        params["lambda_over_mu"] = float(params["lambda_over_mu"]) * self.perturbation.lambda_over_mu_scale
        # reference level on the perturbed scene itself (no separate finer mesh: the
        # simulated robot is one fixed body, and its cost must stay within a scan's time)
        self.predictor = Predictor(scene, None, params)
        n = len(self.predictor.joint_names)
        self.joint_offset_m = rng.uniform(-self.perturbation.backlash_m, self.perturbation.backlash_m, n)
        self._lock = threading.Lock()

    @property
    def joint_names(self) -> list[str]:
        return self.predictor.joint_names

    def true_joint_positions(self, joint_positions_m: dict[str, float]) -> np.ndarray:
        """Joint vector in predictor order with backlash offsets, clipped to the limits."""
        p = self.predictor.params
        missing = [j for j in self.joint_names if j not in joint_positions_m]
        if missing:
            raise ValueError(f"simulated robot: no position for joints {missing}")
        q = np.array([joint_positions_m[j] for j in self.joint_names], float) + self.joint_offset_m
        n_act = len(self.joint_names) - 2
        q[:n_act] = np.clip(q[:n_act], p["stroke_min_m"], p["stroke_max_m"])
        q[n_act:] = np.clip(q[n_act:], p["platform_min_m"], p["platform_max_m"])
        return q

    def skin(self, joint_positions_m: dict[str, float], bar_pressure_pa: dict[str, float]):
        """``(vertices [m], faces, prediction)`` of the simulated robot's outer skin."""
        q = self.true_joint_positions(joint_positions_m)
        p = self.predictor.params
        pressures = {b: float(np.clip(bar_pressure_pa.get(b, 0.0), p["pressure_min_pa"], p["pressure_max_pa"]))
                     for b in self.predictor.bar_names}
        with self._lock:  # the solver caches factorisations: one solve at a time
            pred = self.predictor.predict(q, pressures, fidelity=self.fidelity)
        return pred.skin_vertices, pred.faces, pred
