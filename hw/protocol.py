"""MAVLink facts shared by the bridges and the simulated boards: the MAVLink 2
dialect, autopilot mode numbers, setpoint type masks and frame conversions.

Mode numbers are the ``custom_mode`` a HEARTBEAT reports. ArduPilot numbers
its modes per vehicle (Rover GUIDED = 15, HOLD = 4; Copter STABILIZE = 0,
GUIDED = 4, LOITER = 5, LAND = 9) and takes MAV_CMD_DO_SET_MODE with
``param2`` = that number. PX4 packs ``main_mode << 16 | sub_mode << 24``
(OFFBOARD = main 6; AUTO.LOITER = main 4 sub 3; AUTO.LAND = main 4 sub 6;
POSCTL = main 3) and takes ``param2`` = main, ``param3`` = sub.

Frames: our world is x north, y west, z up with yaw ψ counter-clockwise;
MAVLink's LOCAL_NED is north, east, down with yaw clockwise from north, and the
body is FRD. So north = x, east = −y, down = −z, roll = φ, pitch = −θ, yaw = −ψ.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from pymavlink import mavutil

# MAVLink 2 framing (needed for signing): pymavlink picks v1 unless MAVLINK20 was set
# before its first import, so switch the dialect explicitly.
if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect("ardupilotmega")

M = mavutil.mavlink

ARDUPILOT = "ardupilot"
PX4 = "px4"
AUTOPILOTS = (ARDUPILOT, PX4)

ROVER_HOLD, ROVER_RTL, ROVER_GUIDED = 4, 11, 15
COPTER_STABILIZE, COPTER_GUIDED, COPTER_LOITER, COPTER_RTL, COPTER_LAND = 0, 4, 5, 6, 9


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4's packed ``custom_mode`` (as its HEARTBEAT reports it)."""
    return (main << 16) | (sub << 24)


PX4_POSCTL = px4_mode(3)
PX4_LOITER = px4_mode(4, 3)
PX4_LAND = px4_mode(4, 6)
PX4_RTL = px4_mode(4, 5)  # AUTO.RTL: main mode AUTO, sub mode AUTO_RTL
PX4_OFFBOARD = px4_mode(6)


@dataclass(frozen=True)
class CopterModes:
    """A multicopter autopilot's modes: the one at boot, the guided (setpoint) one, LAND,
    the hold its failsafe falls back to, and every mode a board accepts."""

    initial: int
    guided: int
    land: int
    hold: int
    valid: tuple[int, ...]


COPTER_MODES = {
    ARDUPILOT: CopterModes(
        COPTER_STABILIZE,
        COPTER_GUIDED,
        COPTER_LAND,
        COPTER_LOITER,
        (COPTER_STABILIZE, COPTER_GUIDED, COPTER_LOITER, COPTER_LAND),
    ),
    PX4: CopterModes(
        PX4_POSCTL,
        PX4_OFFBOARD,
        PX4_LAND,
        PX4_LOITER,
        (PX4_POSCTL, PX4_LOITER, PX4_LAND, PX4_OFFBOARD),
    ),
}

GUIDED_TIMEOUT = 3.0  # ArduPilot GUID_TIMEOUT [s]: stop without a new setpoint
GCS_FAILSAFE_TIMEOUT = 5.0  # ArduPilot FS_GCS_TIMEOUT [s]: GCS heartbeats missing -> failsafe
OFFBOARD_LOSS_TIMEOUT = 1.0  # PX4 COM_OF_LOSS_T [s]: leave OFFBOARD without setpoints
OFFBOARD_PRESTREAM = 1.0  # [s] of setpoints PX4 wants before accepting OFFBOARD


def set_mode_params(autopilot: str, custom_mode: int) -> tuple[float, float, float]:
    """``(param1, param2, param3)`` of MAV_CMD_DO_SET_MODE for ``custom_mode``."""
    flag = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if autopilot == PX4:
        return flag, (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return flag, custom_mode, 0


def custom_mode_from_params(autopilot: str, param2: float, param3: float) -> int:
    """The inverse of :func:`set_mode_params` (the board side)."""
    if autopilot == PX4:
        return px4_mode(int(param2), int(param3))
    return int(param2)


# Velocity + yaw rate: ignore position, acceleration and yaw.
VELOCITY_YAW_RATE_MASK = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
# Attitude quaternion + body yaw rate + thrust: ignore the roll and pitch rates.
ATTITUDE_YAW_RATE_MASK = (
    M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
)


def time_boot_ms(now: float) -> int:
    """A ``time_boot_ms`` stamp (uint32 [ms], wrapping) from a time [s]."""
    return int(now * 1e3) & 0xFFFFFFFF


def velocity_setpoint(stamp_ms: int, target, frame: int, velocity, yaw_rate: float) -> tuple:
    """SET_POSITION_TARGET_LOCAL_NED fields: velocity (NED or body) [m/s] and yaw rate [rad/s]."""
    vx, vy, vz = (float(v) for v in velocity)
    return (
        "set_position_target_local_ned",
        stamp_ms,
        *target,
        frame,
        VELOCITY_YAW_RATE_MASK,
        0.0,
        0.0,
        0.0,
        vx,
        vy,
        vz,
        0.0,
        0.0,
        0.0,
        0.0,
        float(yaw_rate),
    )


def euler_to_quaternion(roll, pitch, yaw) -> list[float]:
    """ZYX Euler angles [rad] -> (w, x, y, z)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return [
        float(cr * cp * cy + sr * sp * sy),
        float(sr * cp * cy - cr * sp * sy),
        float(cr * sp * cy + sr * cp * sy),
        float(cr * cp * sy - sr * sp * cy),
    ]


def quaternion_to_euler(q) -> tuple[float, float, float]:
    """(w, x, y, z) -> ZYX Euler angles (roll, pitch, yaw) [rad]."""
    w, x, y, z = (float(c) for c in q)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float(roll), float(pitch), float(yaw)


def rotate_yaw(x, y, yaw) -> tuple[float, float]:
    """A horizontal vector turned by ``yaw`` [rad] (body yaw frame -> NED for a yaw of NED)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * x - s * y, s * x + c * y


def world_to_ned(vector) -> np.ndarray:
    """(x north, y west, z up) -> (north, east, down), and back (the map is its own
    inverse); the same for velocities."""
    x, y, z = vector
    return np.array([x, -y, -z])
