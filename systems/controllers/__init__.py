"""Controllers: PID (continuous and discrete) and state feedback (static and servo)."""

from modelfirst.systems.controllers.pid import (
    ControllerStatus,
    DiscretePid,
    DiscretePid_,
    Pid,
    Pid_,
    PidConfig,
)
from modelfirst.systems.controllers.state_feedback import (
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
