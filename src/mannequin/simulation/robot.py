"""The simulated robot's skin, for the mock scanner.

An achieved error measured in simulation is only honest if the robot that is scanned is
not the planner's own model. So the simulated robot is the physics predictor at a high
fidelity (``reference`` by default: tight tolerances, glued layers solved together) on a
copy of the robot's scene with perturbed, configurable parameters:

* mount poses: each actuator's push direction tilted by a random angle
  ~ N(0, ``push_dir_sigma_rad``) about a random axis perpendicular to it;
* backlash: each joint's real position differs from the commanded/measured one by a fixed
  random offset, uniform in ``[-backlash_m, backlash_m]`` (clipped to the joint limits);
* materials: the Lamé ratio lambda/mu of the silicones scaled by ``lambda_over_mu_scale``;
* mount offsets: each actuator's mount displaced along its push direction by
  ``mount_offset_m`` (sign random per actuator), so its true stroke is the commanded one
  plus or minus that much (clipped to the limits).

All perturbations are seeded, so a trial is repeatable.

Joint limits are the predictor's (its config ranges narrowed by the robot description,
config/robot.yaml: the same limits the planner plans within). A measured position may lie
a little beyond a limit: a stepper counts whole steps and a move is done within the
driver's positioning tolerance, so a plan at the limit lands up to that much over it.
Positions within ``limit_tolerance_m`` of the range are the mechanism at its end stop
(clipped to the limit); farther out is a fault and refused, naming the joints.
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
    mount_offset_m: float = 0.0

    def __post_init__(self):
        for name in ("push_dir_sigma_rad", "backlash_m", "mount_offset_m"):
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


def driver_tolerances() -> tuple[float, float]:
    """(actuator, stepper) positioning tolerance [m] of the drivers (``default_tolerance_m`` of
    config/actuator_driver.yaml and stepper_driver.yaml), at least one step of the stepper
    (hardware.yaml ``emulator.stepper``: lead x step angle / microsteps)."""
    from mannequin.config import node_parameters
    from mannequin.hardware.config import load_config

    st = load_config().get("emulator", {}).get("stepper", {})
    step = float(st.get("lead_m", 0.0)) * float(st.get("step_angle_deg", 0.0)) / 360.0 / int(st.get("microsteps", 1))
    actuator = node_parameters("actuator_driver.yaml", "actuator_driver")
    stepper = node_parameters("stepper_driver.yaml", "stepper_driver")
    return float(actuator["default_tolerance_m"]), max(float(stepper["default_tolerance_m"]), step)


class SimulatedSkin:
    """Skin shape of the simulated robot for given true joint positions and bar pressures.

    ``predictor_params``: the deformation predictor's parameters (flat names, as in
    config/deformation_predictor.yaml); the scene is built from them, then perturbed.
    ``fidelity``: predictor level used for the simulated robot; at ``fem_pass`` (the shell)
    the skin settles ``newton_iterations`` Newton iterations from the state it was in
    (from the Laplacian start the first time), so its shapes follow its own history as
    a real skin's do, and a small change of the joints changes the shape a little.
    ``newton_iterations``: that budget (None: the predictor's ``fem_pass_newton_iterations``).
    ``limit_tolerance_m``: how far beyond a joint limit a measured position still counts
    as at the limit (default :func:`driver_tolerances`: the drivers' positioning tolerances).
    """

    def __init__(
        self,
        predictor_params: dict | None = None,
        perturbation: Perturbation | None = None,
        fidelity: str = "reference",
        limit_tolerance_m: tuple[float, float] | None = None,
        newton_iterations: int | None = None,
    ) -> None:
        from mannequin.physics.predictor import DEFAULTS, FIDELITIES, Predictor

        if fidelity not in FIDELITIES:
            raise ValueError(f"unknown fidelity {fidelity!r}: expected one of {FIDELITIES}")
        self.fidelity = fidelity
        self.perturbation = perturbation or Perturbation()
        params = {k: v for k, v in (predictor_params or {}).items() if k in DEFAULTS}
        base = Predictor.from_params(params)
        rng = np.random.default_rng(self.perturbation.seed)
        scene = dataclasses.replace(
            base.scene, push_dir=tilt_directions(base.scene.push_dir, self.perturbation.push_dir_sigma_rad, rng)
        )
        scene.meta = dict(base.scene.meta)
        params = dict(base.params)
        params["lambda_over_mu"] = float(params["lambda_over_mu"]) * self.perturbation.lambda_over_mu_scale
        # the robot follows its own path: each shape continues from the last one it took
        params["warm_start_max_m"] = 1.0
        params["warm_start_cache"] = 1  # the one state the skin is in
        params["fem_pass_from_last_state"] = True
        if newton_iterations is not None:
            if int(newton_iterations) < 1:
                raise ValueError(f"newton_iterations must be >= 1, got {newton_iterations}")
            params["fem_pass_newton_iterations"] = int(newton_iterations)
        # reference level on the perturbed scene itself (no separate finer mesh: the
        # simulated robot is one fixed body, and its cost must stay within a scan's time)
        self.predictor = Predictor(scene, None, params)
        n = len(self.predictor.joint_names)
        self.joint_offset_m = rng.uniform(-self.perturbation.backlash_m, self.perturbation.backlash_m, n)
        # mount offsets from their own stream: the other perturbations of a seed stay as they were
        signs = np.random.default_rng([self.perturbation.seed, 1]).choice([-1.0, 1.0], n - 2)
        self.joint_offset_m[: n - 2] += self.perturbation.mount_offset_m * signs
        self.lower_m, self.upper_m = self.predictor.joint_limits()
        tol_act, tol_plat = limit_tolerance_m if limit_tolerance_m is not None else driver_tolerances()
        if not (np.isfinite(tol_act) and np.isfinite(tol_plat) and tol_act >= 0 and tol_plat >= 0):
            raise ValueError(f"limit_tolerance_m must be finite and >= 0, got {limit_tolerance_m}")
        self.limit_tolerance_m = np.r_[np.full(n - 2, tol_act), np.full(2, tol_plat)]
        self._lock = threading.Lock()

    @property
    def joint_names(self) -> list[str]:
        return self.predictor.joint_names

    def true_joint_positions(self, joint_positions_m: dict[str, float]) -> np.ndarray:
        """Joint vector in predictor order with backlash offsets, clipped to the limits.

        ValueError when a measured position is beyond a limit by more than the tolerance."""
        missing = [j for j in self.joint_names if j not in joint_positions_m]
        if missing:
            raise ValueError(f"simulated robot: no position for joints {missing}")
        measured = np.array([joint_positions_m[j] for j in self.joint_names], float)
        lo, hi, tol = self.lower_m, self.upper_m, self.limit_tolerance_m
        bad = [
            f"{j}={x:.6g}" for j, x, a, b, t in zip(self.joint_names, measured, lo, hi, tol) if not a - t <= x <= b + t
        ]
        if bad:
            raise ValueError(
                f"joint position beyond its limit by more than the positioning tolerance: {bad} "
                f"(limits: strokes [{lo[0]:g}, {hi[0]:g}] m, platforms [{lo[-1]:g}, {hi[-1]:g}] m, "
                f"tolerance {tol[0] * 1e3:g} / {tol[-1] * 1e3:g} mm)"
            )
        return np.clip(measured + self.joint_offset_m, lo, hi)

    def skin(self, joint_positions_m: dict[str, float], bar_pressure_pa: dict[str, float]):
        """``(vertices [m], faces, prediction)`` of the simulated robot's outer skin."""
        q = self.true_joint_positions(joint_positions_m)
        p = self.predictor.params
        pressures = {
            b: float(np.clip(bar_pressure_pa.get(b, 0.0), p["pressure_min_pa"], p["pressure_max_pa"]))
            for b in self.predictor.bar_names
        }
        with self._lock:  # the solver caches factorisations: one solve at a time
            pred = self.predictor.predict(q, pressures, fidelity=self.fidelity)
        return pred.skin_vertices, pred.faces, pred
