"""The multicopter profile: ArduPilot Copter (GUIDED) or PX4 (OFFBOARD) with the
``MulticopterVelocity`` (or ``Multicopter``) plant's ports (plain Python, used by
:class:`~modelfirst.hw.machine.BridgeMachine` and
:class:`~modelfirst.hw.bridge.CopterBridge`).

``control="velocity"``: input ``command`` = (v_x, v_y, v_z [m/s] world frame,
ψ̇ [rad/s]) streamed as SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED with the velocity +
yaw-rate type mask. ``control="attitude"``: input ``attitude`` = (φ, θ [rad],
ψ̇ [rad/s], thrust [N]) streamed as SET_ATTITUDE_TARGET: the quaternion of (φ, θ, the
current ψ), body yaw rate, thrust / ``max_thrust`` in [0, 1]. Output ``state`` =
(x, y, z, v_x, v_y, v_z, φ, θ, ψ) in our world frame (x north, y west, z up). A
``land`` input (> 0.5) lands it.

ArduPilot: after arming, MAV_CMD_NAV_TAKEOFF to ``takeoff_altitude`` (phase TAKEOFF);
setpoints stream once 95 % of it is reached. PX4: setpoints (zero, on the ground)
stream for ``prestream_time`` before OFFBOARD is requested, and through arming.
Landing requests the autopilot's LAND mode (phase LANDING), LANDED once it disarms.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from modelfirst.hw.machine import STOP_TIMEOUT, Phase, Profile, VehicleState, command_long
from modelfirst.hw.protocol import (
    ATTITUDE_YAW_RATE_MASK,
    AUTOPILOTS,
    COPTER_MODES,
    OFFBOARD_PRESTREAM,
    PX4,
    M,
    euler_to_quaternion,
    set_mode_params,
    time_boot_ms,
    velocity_setpoint,
    world_to_ned,
)
from modelfirst.hw.telemetry import TELEMETRY_INDEX as T
from modelfirst.systems.validation import check_choice, check_positive

CONTROLS = ("velocity", "attitude")
TAKEOFF_REACHED = 0.95  # fraction of the take-off altitude that ends TAKEOFF
LAND_DESCENT_SPEED = 0.5  # [m/s] the slowest descent of the autopilots' LAND


def _copter_rates() -> dict[str, float]:
    return {
        "LOCAL_POSITION_NED": 20.0,
        "ATTITUDE": 20.0,
        "GLOBAL_POSITION_INT": 5.0,
        "SYS_STATUS": 2.0,
        "SERVO_OUTPUT_RAW": 5.0,
    }


@dataclass(frozen=True, kw_only=True)
class CopterProfile(Profile):
    """A multicopter under ArduPilot Copter or PX4 (module text).

    Parameters
    ----------
    autopilot : str
        ``"ardupilot"`` (Copter GUIDED) or ``"px4"`` (OFFBOARD).
    control : str
        ``"velocity"`` or ``"attitude"``.
    takeoff_altitude : float
        [m] the ArduPilot take-off height, reached before setpoints stream.
    max_thrust : float or None
        [N] the thrust at full throttle; needed with ``control="attitude"``.
    prestream_time : float
        [s] PX4 only (0 for ArduPilot): how long zero setpoints stream before OFFBOARD
        is requested (PX4 wants 1 s of them; the default keeps a 0.5 s margin for the
        link).
    message_rates : Mapping[str, float]
        {message: Hz}; default LOCAL_POSITION_NED and ATTITUDE at 20 Hz,
        GLOBAL_POSITION_INT and SERVO_OUTPUT_RAW at 5 Hz, SYS_STATUS at 2 Hz.

    Example
    -------
    >>> profile = CopterProfile(autopilot="px4", control="attitude", max_thrust=29.4)
    >>> profile.input_name, profile.prestream_time
    ('attitude', 1.5)
    >>> profile.safe_stop_messages()[0][3] == M.MAV_CMD_DO_SET_MODE  # LAND, not disarm
    True
    """

    control: str = "velocity"
    takeoff_altitude: float = 2.0
    max_thrust: float | None = None
    prestream_time: float = OFFBOARD_PRESTREAM + 0.5
    message_rates: Mapping[str, float] = field(default_factory=_copter_rates)

    input_name: str = field(init=False, repr=False, compare=False)
    guided_mode: int = field(init=False, repr=False, compare=False)
    land_mode: int = field(init=False, repr=False, compare=False)

    autopilots = AUTOPILOTS
    input_size = 4
    output_name = "state"
    output_size = 9
    land_input = True

    def __post_init__(self):
        super().__post_init__()
        check_choice("control", self.control, CONTROLS)
        check_positive("takeoff_altitude", self.takeoff_altitude)
        check_positive("prestream_time", self.prestream_time, allow_zero=True)
        if self.max_thrust is not None:
            check_positive("max_thrust", self.max_thrust)
        elif self.control == "attitude":
            raise ValueError("max_thrust [N] is needed with control='attitude'; found None")
        modes = COPTER_MODES[self.autopilot]
        derived = {
            "input_name": "command" if self.control == "velocity" else "attitude",
            "guided_mode": modes.guided,
            "land_mode": modes.land,
        }
        if self.autopilot != PX4:
            derived["prestream_time"] = 0.0
        for name, value in derived.items():
            object.__setattr__(self, name, value)

    def output(self, vehicle: VehicleState) -> np.ndarray:
        """(x, y, z, v_x, v_y, v_z, φ, θ, ψ) [m, m/s, rad] (zeros before telemetry)."""
        t = vehicle.telemetry
        position = world_to_ned(t[T["north"] : T["down"] + 1])
        velocity = world_to_ned(t[T["v_north"] : T["v_down"] + 1])
        attitude = (t[T["roll"]], -t[T["pitch"]], -t[T["yaw"]])
        return np.nan_to_num(np.concatenate([position, velocity, attitude]))

    def setpoint(self, value, vehicle, now, target):
        if self.control == "velocity":
            velocity = world_to_ned(value[:3])
            frame = M.MAV_FRAME_LOCAL_NED
            return velocity_setpoint(time_boot_ms(now), target, frame, velocity, -value[3])
        roll, pitch, yaw_rate, thrust = (float(v) for v in value)
        yaw = float(np.nan_to_num(vehicle.telemetry[T["yaw"]]))
        q = euler_to_quaternion(roll, -pitch, yaw)
        level = float(np.clip(thrust / self.max_thrust, 0.0, 1.0))
        mask = ATTITUDE_YAW_RATE_MASK
        return ("set_attitude_target", time_boot_ms(now), *target, mask, q, 0, 0, -yaw_rate, level)

    def brake_setpoint(self, vehicle, now, target):
        """Zero velocity; under attitude control nothing (zero thrust would drop it):
        PX4 leaves OFFBOARD after COM_OF_LOSS_T, ArduPilot levels after its timeout."""
        if self.control == "velocity":
            return super().brake_setpoint(vehicle, now, target)
        return None

    def after_arming(self):
        return Phase.ACTIVE if self.autopilot == PX4 else Phase.TAKEOFF

    def advance(self, vehicle, land):
        phase = vehicle.phase
        if land and phase in (Phase.TAKEOFF, Phase.ACTIVE, Phase.HOLD):
            return Phase.LANDING
        if phase == Phase.TAKEOFF:
            altitude = -vehicle.telemetry[T["down"]]
            if M.MAV_CMD_NAV_TAKEOFF in vehicle.accepted and altitude >= TAKEOFF_REACHED * (
                self.takeoff_altitude
            ):
                return Phase.ACTIVE
        if phase == Phase.LANDING and not vehicle.armed:
            return Phase.LANDED
        return phase

    def mode_ok(self, vehicle):
        return vehicle.mode == self.guided_mode or (
            vehicle.phase in (Phase.LANDING, Phase.LANDED) and vehicle.mode == self.land_mode
        )

    def request(self, vehicle):
        if vehicle.phase == Phase.TAKEOFF and M.MAV_CMD_NAV_TAKEOFF not in vehicle.accepted:
            return (M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, self.takeoff_altitude)
        if vehicle.phase == Phase.LANDING and vehicle.mode != self.land_mode:
            return (M.MAV_CMD_DO_SET_MODE, *set_mode_params(self.autopilot, self.land_mode))
        return super().request(vehicle)

    def safe_stop_messages(self, target=(1, 1)):
        """A copter is never disarmed in the air: it is told to land (the autopilot
        disarms after touch-down)."""
        params = set_mode_params(self.autopilot, self.land_mode)
        return [command_long(target, M.MAV_CMD_DO_SET_MODE, *params)]

    def stopped(self, armed, mode):
        """Landed and disarmed by the autopilot after touch-down: ArduPilot stays in its
        LAND mode; PX4 switches to Hold when it disarms after an autonomous landing."""
        return not armed and (self.autopilot == PX4 or mode == self.land_mode)

    def stop_timeout(self, vehicle):
        """:data:`~modelfirst.hw.machine.STOP_TIMEOUT` plus the time to descend from the
        last altitude seen at :data:`LAND_DESCENT_SPEED` (the autopilot's final descent,
        ArduPilot LAND_SPEED 0.5 m/s by default; faster higher up, so this bounds it)."""
        altitude = np.nan if vehicle is None else -float(vehicle.telemetry[T["down"]])
        if not np.isfinite(altitude):  # unknown: at least the take-off height
            altitude = self.takeoff_altitude
        return STOP_TIMEOUT + max(altitude, 0.0) / LAND_DESCENT_SPEED
