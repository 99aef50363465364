"""Scan registration (global + robust ICP) and Hausdorff shape errors, ROS-free.

Entry points: :func:`evaluate` (align and measure in one call), :func:`register`,
:func:`plain_icp` (baseline), :func:`surface_errors`, and the file / ROS message
converters in :mod:`mannequin.registration.io`.
"""

from .align import (
    PreparedTarget,
    Registration,
    RegistrationConfig,
    plain_icp,
    pose_error,
    prepare_target,
    register,
    rigid_transform,
    transform_points,
)
from .evaluate import Evaluation, evaluate, write_heatmap
from .metrics import REGION_NAMES, ErrorMetrics, ErrorStats, TargetSurface, error_colors, save_heatmap, surface_errors

__all__ = [
    "Evaluation",
    "ErrorMetrics",
    "ErrorStats",
    "PreparedTarget",
    "REGION_NAMES",
    "Registration",
    "RegistrationConfig",
    "TargetSurface",
    "error_colors",
    "evaluate",
    "plain_icp",
    "pose_error",
    "prepare_target",
    "register",
    "rigid_transform",
    "save_heatmap",
    "surface_errors",
    "transform_points",
    "write_heatmap",
]
