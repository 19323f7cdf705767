"""The motor-board profile with the ``DcMotor`` plant's ports (plain Python, used by
:class:`~modelfirst.hw.machine.BridgeMachine` and
:class:`~modelfirst.hw.bridge.MotorBridge`).

Input ``control`` = voltage u [V] streamed as SET_ACTUATOR_CONTROL_TARGET (group 0,
``controls[0]`` = u / ``u_max`` clipped to [−1, 1]); output ``state`` = ω [rad/s], the
board's NAMED_VALUE_FLOAT ``"omega"``. No mode to set: it is armed, then driven.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelfirst.hw.machine import Profile, VehicleState
from modelfirst.systems.validation import check_positive


@dataclass(frozen=True, kw_only=True)
class MotorProfile(Profile):
    """A DC motor behind a MAVLink motor board.

    Parameters
    ----------
    u_max : float
        [V] the voltage of a full-scale actuator control (1.0).
    message_rates : Mapping[str, float]
        {message: Hz}; default none (the board streams ``"omega"`` by itself).

    Example
    -------
    >>> MotorProfile().setpoint([6.0], None, now=2.0, target=(1, 1))[5][0]
    0.5
    """

    u_max: float = 12.0

    input_name = "control"
    input_size = 1
    output_name = "state"
    output_size = 1

    def __post_init__(self):
        super().__post_init__()
        check_positive("u_max", self.u_max)

    def output(self, vehicle: VehicleState) -> np.ndarray:
        """(ω,) [rad/s], 0 before the first value."""
        return np.array([vehicle.named.get("omega", 0.0)])

    def setpoint(self, value, vehicle, now, target):
        controls = [float(np.clip(value[0] / self.u_max, -1.0, 1.0))] + [0.0] * 7
        return ("set_actuator_control_target", int(now * 1e6), 0, *target, controls)

    def safe_stop_messages(self, target=(1, 1)):
        """Zero control, then disarm."""
        stop = ("set_actuator_control_target", 0, 0, *target, [0.0] * 8)
        return [stop, *super().safe_stop_messages(target)]
