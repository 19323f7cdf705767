"""Standard MAVLink telemetry decoded into one vector (no Drake, no sockets).

:data:`TELEMETRY_FIELDS` names the entries of a bridge's ``telemetry`` output, as the
autopilot sends them: NED / FRD frames, SI units (V, %, rad, rad/s, m, m/s, degrees of
latitude and longitude, µs of servo pulse). An entry is NaN until its message arrives.
"""

from __future__ import annotations

import numpy as np

from modelfirst.hw.protocol import M, quaternion_to_euler, rotate_yaw

TELEMETRY_FIELDS = (
    "battery_voltage_v",
    "battery_remaining_pct",
    "cpu_load_pct",
    "sensors_healthy",
    "roll",
    "pitch",
    "yaw",
    "roll_rate",
    "pitch_rate",
    "yaw_rate",
    "north",
    "east",
    "down",
    "v_north",
    "v_east",
    "v_down",
    "latitude_deg",
    "longitude_deg",
    "altitude_msl_m",
    "relative_altitude_m",
    *(f"servo{k}_us" for k in range(1, 9)),
)
TELEMETRY_INDEX = {name: k for k, name in enumerate(TELEMETRY_FIELDS)}
"""The position of each of :data:`TELEMETRY_FIELDS` in the vector."""
_T = TELEMETRY_INDEX


def decode_telemetry(message, telemetry: np.ndarray) -> bool:
    """Write the fields of a standard telemetry message into ``telemetry`` (in place).

    Parameters
    ----------
    message
        A pymavlink message (or any object with ``get_type()`` and its fields):
        ATTITUDE, LOCAL_POSITION_NED, ODOMETRY (LOCAL_NED only; a body-frame velocity
        is turned into NED by the yaw), GLOBAL_POSITION_INT, SYS_STATUS or
        SERVO_OUTPUT_RAW.
    telemetry : numpy.ndarray
        The vector of :data:`TELEMETRY_FIELDS`, shape ``(len(TELEMETRY_FIELDS),)``.

    Returns
    -------
    bool
        False when the message is not one of them (nothing is written).

    Example
    -------
    >>> mav = M.MAVLink(None)
    >>> telemetry = np.full(len(TELEMETRY_FIELDS), np.nan)
    >>> decode_telemetry(mav.local_position_ned_encode(0, 1.0, 2.0, -3.0, 0, 0, 0), telemetry)
    True
    >>> float(telemetry[TELEMETRY_INDEX["down"]])
    -3.0
    """
    kind = message.get_type()
    if kind == "ATTITUDE":
        telemetry[_T["roll"] : _T["yaw_rate"] + 1] = (
            message.roll,
            message.pitch,
            message.yaw,
            message.rollspeed,
            message.pitchspeed,
            message.yawspeed,
        )
    elif kind == "LOCAL_POSITION_NED":
        telemetry[_T["north"] : _T["v_down"] + 1] = (
            message.x,
            message.y,
            message.z,
            message.vx,
            message.vy,
            message.vz,
        )
    elif kind == "ODOMETRY":
        if message.frame_id != M.MAV_FRAME_LOCAL_NED:
            return True  # another frame (e.g. a vision frame): not ours to mix in
        roll, pitch, yaw = quaternion_to_euler(message.q)
        velocity = np.array([message.vx, message.vy, message.vz])
        if message.child_frame_id == M.MAV_FRAME_BODY_FRD:  # body velocity -> NED
            velocity[:2] = rotate_yaw(velocity[0], velocity[1], yaw)
        telemetry[_T["roll"] : _T["v_down"] + 1] = (
            roll,
            pitch,
            yaw,
            message.rollspeed,
            message.pitchspeed,
            message.yawspeed,
            message.x,
            message.y,
            message.z,
            *velocity,
        )
    elif kind == "GLOBAL_POSITION_INT":
        telemetry[_T["latitude_deg"] : _T["relative_altitude_m"] + 1] = (
            message.lat * 1e-7,
            message.lon * 1e-7,
            message.alt * 1e-3,
            message.relative_alt * 1e-3,
        )
    elif kind == "SYS_STATUS":
        enabled = message.onboard_control_sensors_enabled
        telemetry[: _T["sensors_healthy"] + 1] = (
            message.voltage_battery * 1e-3,
            message.battery_remaining,
            message.load * 0.1,
            float((message.onboard_control_sensors_health & enabled) == enabled),
        )
    elif kind == "SERVO_OUTPUT_RAW":
        telemetry[_T["servo1_us"] :] = [getattr(message, f"servo{k}_raw") for k in range(1, 9)]
    else:
        return False
    return True
