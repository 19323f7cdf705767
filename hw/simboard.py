r"""A simulated autopilot board: one of our plants behind the MAVLink protocol.

It behaves like ArduPilot Rover in GUIDED for the subset the bridge uses:
HEARTBEAT at 1 Hz (type GROUND_ROVER, ArduPilot, custom mode GUIDED = 15),
COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM and MAV_CMD_DO_SET_MODE answered by
COMMAND_ACK (arming is denied outside GUIDED), SET_MODE,
SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED with forward speed vx and
yaw_rate (type mask ignoring the rest), a GUIDED timeout (GUID_TIMEOUT, 3 s)
after which it stops, MAV_CMD_SET_MESSAGE_INTERVAL, and telemetry
(LOCAL_POSITION_NED, ATTITUDE, SYS_STATUS) at 10 Hz.

Frames: the plant's (x, y, θ) with θ counter-clockwise from x are reported in
NED as north = x, east = −y, yaw = −θ (clockwise from north); the bridge maps
them back. Fault injection: ``drop_rate`` (fraction of outgoing messages
lost), ``latency`` [s], ``frozen`` (telemetry stops updating) and
``garbage`` (random bytes between messages). Loopback addresses in tests.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
from pymavlink import mavutil

from hw.link import MavlinkLink
from systems.estimators.kalman import rk4_step
from systems.plants import DcMotor, Unicycle

M = mavutil.mavlink
ROVER_GUIDED = 15
ROVER_HOLD = 4
GUIDED_TIMEOUT = 3.0
# Velocity + yaw-rate setpoint: ignore position, acceleration, yaw (ArduPilot Rover GUIDED).
BODY_VELOCITY_MASK = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)


@dataclass
class Faults:
    drop_rate: float = 0.0
    latency: float = 0.0
    frozen: bool = False
    garbage: bool = False
    deny_arming: bool = False  # answer MAV_RESULT_DENIED to every arming request


class SimBoard:
    """A rover board on ``url`` (e.g. ``udpin:127.0.0.1:14560``), stepped in real time."""

    mav_type = M.MAV_TYPE_GROUND_ROVER
    telemetry_period = 0.1

    def __init__(
        self,
        url: str,
        *,
        robot: Unicycle | None = None,
        seed: int = 0,
        signing_key=None,
        require_signing=False,
        faults: Faults | None = None,
    ):
        self.link = MavlinkLink(
            url,
            source_system=1,
            source_component=1,
            signing_key=signing_key,
            require_signing=require_signing,
        )
        self.robot = robot or Unicycle()
        self.state = np.zeros(3)
        self.command = np.zeros(2)
        self.last_setpoint = -np.inf
        self.mode = ROVER_HOLD
        self.armed = False
        self.faults = faults or Faults()
        self.rng = np.random.default_rng(seed)
        self._clock = None
        self._next_heartbeat = 0.0
        self._next_telemetry = 0.0
        self.setpoints = 0
        self.applied = np.zeros(2)
        self._stop = threading.Event()
        self._thread = None

    # --- protocol ------------------------------------------------------------------

    def _send(self, name, *fields):
        if self.rng.random() < self.faults.drop_rate:
            return
        if self.faults.latency:
            time.sleep(self.faults.latency)  # the board's own processing delay (fault)
        if self.faults.garbage:
            self.link.connection.write(bytes(self.rng.integers(0, 256, 16, dtype=np.uint8)))
        self.link.send(name, *fields)

    def _ack(self, command, result):
        self._send("command_ack", command, result)

    def _handle(self, message, now):
        kind = message.get_type()
        if kind == "COMMAND_LONG":
            if message.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                if message.param1 == 1 and (self.mode != ROVER_GUIDED or self.faults.deny_arming):
                    self._ack(message.command, M.MAV_RESULT_DENIED)
                else:
                    self.armed = message.param1 == 1
                    self._ack(message.command, M.MAV_RESULT_ACCEPTED)
            elif message.command == M.MAV_CMD_DO_SET_MODE:
                self.mode = int(message.param2)
                self._ack(message.command, M.MAV_RESULT_ACCEPTED)
            elif message.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                self._ack(message.command, M.MAV_RESULT_ACCEPTED)
            else:
                self._ack(message.command, M.MAV_RESULT_UNSUPPORTED)
        elif kind == "SET_MODE":
            self.mode = int(message.custom_mode)
        else:
            self._setpoint(message, now)

    # --- the rover (a subclass overrides these three for another vehicle) ---------------

    def _setpoint(self, message, now):
        if message.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            if message.coordinate_frame == M.MAV_FRAME_BODY_NED and self.mode == ROVER_GUIDED:
                self.command = np.array([message.vx, -message.yaw_rate])  # NED yaw rate is CW
                self.last_setpoint = now
                self.setpoints += 1

    def _integrate(self, dt, now):
        fresh = now - self.last_setpoint <= GUIDED_TIMEOUT
        u = self.command if (self.armed and self.mode == ROVER_GUIDED and fresh) else np.zeros(2)
        self.applied = u
        if dt > 0:
            self.state = rk4_step(self.robot, self.state, u, dt, max(1, int(dt / 0.005)))

    def _telemetry(self, now):
        ms = int(now * 1e3) & 0xFFFFFFFF
        x, y, theta = self.state
        v = self.applied[0]
        self._send("local_position_ned", ms, x, -y, 0.0, v * np.cos(theta), -v * np.sin(theta), 0.0)
        self._send("attitude", ms, 0.0, 0.0, -theta, 0.0, 0.0, -self.applied[1])
        self._send("sys_status", 0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)

    def step(self, now: float | None = None):
        """Process messages, advance the plant to ``now`` [s], send what is due."""
        now = time.monotonic() if now is None else now
        for message in self.link.poll():
            self._handle(message, now)
        dt = 0.0 if self._clock is None else now - self._clock
        self._clock = now
        self._integrate(dt, now)
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            armed = M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed
            autopilot = M.MAV_AUTOPILOT_ARDUPILOTMEGA
            self._send("heartbeat", self.mav_type, autopilot, base, self.mode, M.MAV_STATE_ACTIVE)
        if now >= self._next_telemetry and not self.faults.frozen:
            self._next_telemetry = now + self.telemetry_period
            self._telemetry(now)

    # --- running ------------------------------------------------------------------

    def serve(self, duration: float | None = None, period: float = 0.005):
        """Step every ``period`` [s] (wall clock) until ``duration`` or :meth:`stop`."""
        end = None if duration is None else time.monotonic() + duration
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            self.step()
            self._stop.wait(period)

    def start(self):
        """Serve in a background thread (tests, rehearsal sessions)."""
        self._thread = threading.Thread(target=self.serve, daemon=True)
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.link.close()


class MotorBoard(SimBoard):
    """A motor board: :class:`~systems.plants.DcMotor` behind a transport delay.

    Takes SET_ACTUATOR_CONTROL_TARGET (group 0, ``controls[0]`` × 12 V), applies
    it ``delay`` [s] later (the board's own latency, what identification should
    find), drops to 0 V when no command came for 0.5 s or when disarmed, and
    reports the speed as NAMED_VALUE_FLOAT ``"omega"`` [rad/s] at 100 Hz.
    Arming needs no mode.
    """

    mav_type = M.MAV_TYPE_GENERIC
    telemetry_period = 0.01
    u_max = 12.0
    timeout = 0.5

    def __init__(self, url: str, *, motor=None, delay: float = 0.02, **kwargs):
        super().__init__(url, **kwargs)
        self.motor = motor or DcMotor()
        self.delay = float(delay)
        self.state = np.zeros(1)
        self.mode = 0
        self._queue: list[tuple[float, float]] = []

    def _handle(self, message, now):
        if (
            message.get_type() == "COMMAND_LONG"
            and message.command == M.MAV_CMD_COMPONENT_ARM_DISARM
        ):
            self.armed = message.param1 == 1
            self._ack(
                message.command,
                M.MAV_RESULT_DENIED if self.faults.deny_arming else M.MAV_RESULT_ACCEPTED,
            )
            if self.faults.deny_arming:
                self.armed = False
            return
        super()._handle(message, now)

    def _setpoint(self, message, now):
        if message.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and message.group_mlx == 0:
            self._queue.append((now + self.delay, float(message.controls[0]) * self.u_max))
            self.last_setpoint = now
            self.setpoints += 1

    def _integrate(self, dt, now):
        while len(self._queue) > 1 and self._queue[1][0] <= now:
            self._queue.pop(0)
        voltage = self._queue[0][1] if self._queue and self._queue[0][0] <= now else 0.0
        if not self.armed or now - self.last_setpoint > self.timeout:
            voltage = 0.0
        self.applied = np.array([voltage])
        if dt > 0:
            self.state = rk4_step(self.motor, self.state, self.applied, dt, max(1, int(dt / 0.002)))

    def _telemetry(self, now):
        self._send("named_value_float", int(now * 1e3) & 0xFFFFFFFF, b"omega", float(self.state[0]))
