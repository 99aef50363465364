"""A trial without ROS (:mod:`.runner`): the stages, the closed loop's rounds and the result,
against a :class:`~mannequin.trial.runner.TrialPort` that shape_commander implements over ROS."""

from mannequin.trial.runner import (
    LOOP_STAGE,
    ROUND_STAGES,
    STAGES,
    Canceled,
    Evaluation,
    Feedback,
    Round,
    Scan,
    StageFailed,
    TrialPort,
    TrialRequest,
    TrialResult,
    TrialRunner,
    TrialSettings,
)

__all__ = [
    "LOOP_STAGE",
    "ROUND_STAGES",
    "STAGES",
    "Canceled",
    "Evaluation",
    "Feedback",
    "Round",
    "Scan",
    "StageFailed",
    "TrialPort",
    "TrialRequest",
    "TrialResult",
    "TrialRunner",
    "TrialSettings",
]
