"""Safety blocks: the CBF safety filter, limits and the velocity smoother, the command
watchdog and the collision monitor, with the obstacle geometry they share."""

from modelfirst.systems.safety.cbf import (
    AckermannCbf,
    AckermannHocbf,
    CbfConfig,
    CbfFilter,
    CbfModel,
    CbfStatus,
    DoubleIntegratorCbf,
    SafetyFilter,
    UnicycleCbf,
    solve_cbf_qp,
)
from modelfirst.systems.safety.collision_monitor import (
    CollisionMonitor,
    MonitorStatus,
    Zone,
    time_to_collision,
    zone_intersects,
)
from modelfirst.systems.safety.geometry import (
    MOVING_SIZE,
    GridDistance,
    MovingObstacleSource,
    Obstacles,
    moving_circles,
    signed_distances,
)
from modelfirst.systems.safety.limits import (
    MakeCommandSaturation,
    SmootherStatus,
    VelocitySmoother,
    VelocitySmootherConfig,
    smooth_step,
)
from modelfirst.systems.safety.watchdog import CommandStamp, CommandWatchdog, WatchdogStatus

__all__ = [
    "MOVING_SIZE",
    "AckermannCbf",
    "AckermannHocbf",
    "CbfConfig",
    "CbfFilter",
    "CbfModel",
    "CbfStatus",
    "CollisionMonitor",
    "CommandStamp",
    "CommandWatchdog",
    "DoubleIntegratorCbf",
    "GridDistance",
    "MakeCommandSaturation",
    "MonitorStatus",
    "MovingObstacleSource",
    "Obstacles",
    "SafetyFilter",
    "SmootherStatus",
    "UnicycleCbf",
    "VelocitySmoother",
    "VelocitySmootherConfig",
    "WatchdogStatus",
    "Zone",
    "moving_circles",
    "signed_distances",
    "smooth_step",
    "solve_cbf_qp",
    "time_to_collision",
    "zone_intersects",
]
