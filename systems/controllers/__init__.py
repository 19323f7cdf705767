"""Controllers: PID (continuous and discrete), state feedback (static and servo), linear and
LTV MPC, bang-bang, energy swing-up, waypoint following, (regulated) pure pursuit, the dynamic
window and a multicopter velocity mission.

A controller's output is named by what it drives: ``control`` for a plant's input vector,
``command`` for the (v, ω) of a mobile base (or a copter's velocity command).
"""

from modelfirst.systems.controllers.bang_bang import BangBang, BangBangMode
from modelfirst.systems.controllers.dwa import (
    DwaConfig,
    DwaStatus,
    DwaWeights,
    DynamicWindow,
    evaluate_window,
    rollouts,
)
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
from modelfirst.systems.controllers.pure_pursuit import (
    PurePursuit,
    PurePursuitConfig,
    PurePursuitLaw,
    PursuitPath,
    PursuitStatus,
    pursuit_curvature,
    pursuit_steering,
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
    "DwaConfig",
    "DwaStatus",
    "DwaWeights",
    "DynamicWindow",
    "EnergySwingUp",
    "LinearMpc",
    "MissionPhase",
    "MpcConfig",
    "MpcQp",
    "MpcStatus",
    "Pid",
    "PidConfig",
    "Pid_",
    "PurePursuit",
    "PurePursuitConfig",
    "PurePursuitLaw",
    "PursuitPath",
    "PursuitStatus",
    "ServoStateFeedback",
    "ServoStateFeedback_",
    "StateFeedback",
    "StateFeedback_",
    "SwingUpMode",
    "UnicycleTrackingMpc",
    "VelocityMission",
    "WaypointFollower",
    "evaluate_window",
    "pursuit_curvature",
    "pursuit_steering",
    "rollouts",
]
