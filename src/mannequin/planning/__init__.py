"""Planning the imitation of a target body (ROS-free): see :mod:`mannequin.planning.planner`."""
from .model import ShapeModel, from_predictor, robot_model
from .planner import LsqOptions, Plan, PredictedError, per_patch_commands, plan, plan_lsq, plan_per_patch, skin_error
from .targets import (
    TABLE_I_RANGES,
    Target,
    body_from_measurements,
    check_measurements,
    check_near_robot,
    imitable_ranges,
    load_target,
    target_from_mesh,
)

__all__ = [
    "LsqOptions", "Plan", "PredictedError", "ShapeModel", "TABLE_I_RANGES", "Target", "body_from_measurements",
    "check_measurements", "check_near_robot", "from_predictor", "imitable_ranges", "load_target",
    "per_patch_commands", "plan", "plan_lsq", "plan_per_patch", "robot_model", "skin_error", "target_from_mesh",
]
