"""Planning the imitation of a target body (ROS-free): see :mod:`mannequin.planning.planner`.

Names are imported lazily (PEP 562) so a node can read ``TABLE_I_RANGES`` without paying for
scipy/open3d at start-up.
"""

import importlib

_EXPORTS = {
    "ShapeModel": "model",
    "from_predictor": "model",
    "robot_model": "model",
    "cached_robot_model": "model",
    "PlanCancelled": "model",
    "watched": "model",
    "LsqOptions": "planner",
    "Plan": "planner",
    "PredictedError": "planner",
    "per_patch_commands": "planner",
    "plan": "planner",
    "plan_lsq": "planner",
    "plan_per_patch": "planner",
    "polish": "planner",
    "skin_error": "planner",
    "search_bars": "planner",
    "bar_patches": "planner",
    "TABLE_I_RANGES": "targets",
    "Target": "targets",
    "body_from_measurements": "targets",
    "check_measurements": "targets",
    "check_near_robot": "targets",
    "imitable_ranges": "targets",
    "load_target": "targets",
    "target_from_mesh": "targets",
    "coverage": "coverage",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = (
        getattr(importlib.import_module(f"{__name__}.{mod}"), name)
        if mod != name
        else importlib.import_module(f"{__name__}.{mod}")
    )
    globals()[name] = value
    return value
