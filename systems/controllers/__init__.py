"""Controllers: PID (continuous and discrete), state feedback (static and servo), linear and
LTV MPC, bang-bang, energy swing-up, waypoint following and a multicopter velocity mission.

A controller's output is named by what it drives: ``control`` for a plant's input vector,
``command`` for the (v, ω) of a mobile base (or a copter's velocity command).
"""

from modelfirst.systems.controllers.bang_bang import BangBang, BangBangMode
from modelfirst.systems.controllers.ltv_mpc import UnicycleTrackingMpc
from modelfirst.systems.controllers.mission import MissionPhase, VelocityMission
from modelfirst.systems.controllers.mpc import LinearMpc, MpcConfig, MpcQp, MpcStatus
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
from modelfirst.systems.controllers.swing_up import EnergySwingUp, SwingUpMode
from modelfirst.systems.controllers.waypoints import WaypointFollower

__all__ = [
    "BangBang",
    "BangBangMode",
    "ControllerStatus",
    "DiscretePid",
    "DiscretePid_",
    "EnergySwingUp",
    "LinearMpc",
    "MissionPhase",
    "MpcConfig",
    "MpcQp",
    "MpcStatus",
    "Pid",
    "PidConfig",
    "Pid_",
    "ServoStateFeedback",
    "ServoStateFeedback_",
    "StateFeedback",
    "StateFeedback_",
    "SwingUpMode",
    "UnicycleTrackingMpc",
    "VelocityMission",
    "WaypointFollower",
]
