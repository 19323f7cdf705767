"""Controllers: PID (continuous and discrete) and state feedback (static and servo)."""

from systems.controllers.pid import (
    ControllerStatus,
    DiscretePid,
    DiscretePid_,
    Pid,
    Pid_,
    PidConfig,
)
from systems.controllers.state_feedback import (
    ServoStateFeedback,
    ServoStateFeedback_,
    StateFeedback,
    StateFeedback_,
)

__all__ = [
    "ControllerStatus",
    "DiscretePid",
    "DiscretePid_",
    "Pid",
    "PidConfig",
    "Pid_",
    "ServoStateFeedback",
    "ServoStateFeedback_",
    "StateFeedback",
    "StateFeedback_",
]
