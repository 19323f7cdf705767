"""The rover profile: ArduPilot Rover in GUIDED with the ``Unicycle`` plant's ports
(plain Python, used by :class:`~modelfirst.hw.machine.BridgeMachine` and
:class:`~modelfirst.hw.bridge.RoverBridge`).

Input ``command`` = (v [m/s], ω [rad/s]) streamed as SET_POSITION_TARGET_LOCAL_NED in
BODY_NED (forward speed, yaw rate ψ̇ = −ω: NED yaw is clockwise); output ``pose`` =
(x, y, θ) in our world frame (x north, y west) from LOCAL_POSITION_NED and ATTITUDE.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from modelfirst.hw.machine import Profile, VehicleState
from modelfirst.hw.protocol import ROVER_GUIDED, M, time_boot_ms, velocity_setpoint
from modelfirst.hw.telemetry import TELEMETRY_INDEX as T


def _rover_rates() -> dict[str, float]:
    return {"LOCAL_POSITION_NED": 20.0, "ATTITUDE": 20.0, "SYS_STATUS": 1.0}


@dataclass(frozen=True, kw_only=True)
class RoverProfile(Profile):
    """ArduPilot Rover (GUIDED = 15) driven by forward speed and yaw rate.

    Parameters
    ----------
    message_rates : Mapping[str, float]
        {message: Hz}; default LOCAL_POSITION_NED and ATTITUDE at 20 Hz, SYS_STATUS 1 Hz.

    Example
    -------
    >>> profile = RoverProfile()
    >>> [m[0] for m in profile.safe_stop_messages()]
    ['set_position_target_local_ned', 'command_long']
    """

    message_rates: Mapping[str, float] = field(default_factory=_rover_rates)

    input_size = 2
    output_name = "pose"
    output_size = 3
    guided_mode = ROVER_GUIDED

    def output(self, vehicle: VehicleState) -> np.ndarray:
        """(x, y, θ) [m, m, rad] from NED telemetry (zeros before the first message)."""
        t = vehicle.telemetry
        return np.nan_to_num(np.array([t[T["north"]], -t[T["east"]], -t[T["yaw"]]]))

    def setpoint(self, value, vehicle, now, target):
        v, omega = (float(c) for c in value)
        return velocity_setpoint(
            time_boot_ms(now), target, M.MAV_FRAME_BODY_NED, (v, 0.0, 0.0), -omega
        )

    def safe_stop_messages(self, target=(1, 1)):
        """Zero velocity, then disarm."""
        stop = velocity_setpoint(0, target, M.MAV_FRAME_BODY_NED, (0.0, 0.0, 0.0), 0.0)
        return [stop, *super().safe_stop_messages(target)]
