r"""Simulated autopilot boards: our plants behind the MAVLink protocol, in real time.

:class:`Board` is the protocol every vehicle shares: HEARTBEAT at 1 Hz,
COMMAND_LONG answered by COMMAND_ACK (MAV_CMD_DO_SET_MODE, SET_MODE,
MAV_CMD_COMPONENT_ARM_DISARM with an arming check whose failure comes with a
"PreArm:" STATUSTEXT, MAV_CMD_SET_MESSAGE_INTERVAL for every stream the board
can produce), telemetry streams at their default or requested rates, and
fault injection (:class:`Faults`: drop rate, added latency, frozen telemetry,
garbage bytes, arming denial, and :meth:`Board.reboot`). Vehicles:

* :class:`RoverBoard` — ArduPilot Rover (``Unicycle``): GUIDED (15) takes
  SET_POSITION_TARGET_LOCAL_NED in BODY_NED (forward speed + yaw rate); it stops
  after GUID_TIMEOUT (3 s) without a setpoint; arming only in GUIDED.
* :class:`CopterBoard` — a multicopter (``MulticopterVelocity`` /
  ``Multicopter``) as ArduPilot Copter or PX4 (``autopilot``). ArduPilot: GUIDED
  (4), MAV_CMD_NAV_TAKEOFF (armed, landed, in GUIDED) climbs at up to 1 m/s to
  the requested height (slowing down on the way: v_z = min(1, 1.5 Δz)), velocity
  setpoints (LOCAL_NED or BODY_NED) and SET_ATTITUDE_TARGET are obeyed once
  airborne (the first one ends the take-off), hold after 3 s without one,
  LAND (9) descends at 0.5 m/s, a landed vehicle disarms 1 s after touch-down or
  10 s after arming without a take-off. PX4: OFFBOARD is refused
  (TEMPORARILY_REJECTED, as PX4's commander does) unless setpoints have been
  streaming at ≥ 2 Hz for 1 s; setpoints are obeyed from the ground; after
  COM_OF_LOSS_T (1 s) without one it leaves OFFBOARD for AUTO.LOITER (hold);
  AUTO.LAND descends at 0.7 m/s and disarms 2 s after touch-down. The ground is
  the plane z = 0.
* :class:`MotorBoard` — a ``DcMotor`` behind a transport delay (below).

Loopback addresses in tests.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from modelfirst.hw.link import MavlinkLink
from modelfirst.hw.protocol import (
    ARDUPILOT,
    AUTOPILOTS,
    COPTER_MODES,
    GCS_FAILSAFE_TIMEOUT,
    GUIDED_TIMEOUT,
    OFFBOARD_LOSS_TIMEOUT,
    OFFBOARD_PRESTREAM,
    PX4,
    ROVER_GUIDED,
    ROVER_HOLD,
    M,
    custom_mode_from_params,
    euler_to_quaternion,
    quaternion_to_euler,
    rotate_yaw,
    world_to_ned,
)
from modelfirst.systems.numerics import rk4_step
from modelfirst.systems.plants import DcMotor, Multicopter, MulticopterVelocity, Unicycle
from modelfirst.systems.validation import check_choice, check_positive

HOME = (43.6045, 1.4440, 150.0)  # latitude [deg], longitude [deg], altitude MSL [m]
EARTH_RADIUS = 6_378_137.0


@dataclass
class Faults:
    drop_rate: float = 0.0  # fraction of outgoing messages lost
    latency: float = 0.0  # [s] added before every outgoing message
    frozen: bool = False  # telemetry stops updating
    garbage: float = 0.0  # probability that 16 random bytes precede a message
    deny_arming: bool = False  # every arming request fails its pre-arm check

    def __post_init__(self):
        for name in ("drop_rate", "garbage"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1]; found {getattr(self, name)}")
        check_positive("latency", self.latency, allow_zero=True)


class Board:
    """The protocol shared by every simulated board (see the module text).

    A vehicle subclass sets ``mav_type``, ``autopilot``, ``modes`` (valid custom
    modes), ``initial_mode``, ``streams`` (message name -> default period [s]) and
    implements :meth:`message`, :meth:`integrate` and, as needed,
    :meth:`arming_check`, :meth:`mode_check`, :meth:`command` and :meth:`setpoint`.
    """

    mav_type = M.MAV_TYPE_GENERIC
    autopilot = ARDUPILOT
    modes: tuple[int, ...] = (0,)
    initial_mode = 0
    guided: int | None = None  # the mode that takes setpoints
    gcs_failsafe_mode: int | None = None  # entered after GCS_FAILSAFE_TIMEOUT without heartbeat
    streams: ClassVar[dict[str, float]] = {}
    step_size = 0.005  # integration sub-step [s]

    def __init__(
        self,
        url: str,
        *,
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
        self.faults = faults or Faults()
        self.rng = np.random.default_rng(seed)
        self.periods = dict(self.streams)
        self.setpoints = 0
        self.statustexts: list[str] = []
        self._stop = threading.Event()
        self._thread = None
        self._silent_until = -np.inf
        self._reboot_pending = False
        self._boot(time.monotonic())

    def _boot(self, now):
        self.mode = self.initial_mode
        self.armed = False
        self.armed_at = -np.inf
        self.last_setpoint = -np.inf
        self.last_gcs_heartbeat = np.inf  # the failsafe is armed by a first heartbeat
        self.boot_time = now
        self._clock = None
        self._next_heartbeat = now
        self._due = {name: now for name in self.periods}

    # --- output ---------------------------------------------------------------------

    def _send(self, name, *fields):
        if self.rng.random() < self.faults.drop_rate:
            self.link.mav.seq = (self.link.mav.seq + 1) % 256  # lost on the air: seq spent
            return
        if self.faults.latency:
            time.sleep(self.faults.latency)  # the board's own processing delay (fault)
        if self.rng.random() < self.faults.garbage:
            self.link.connection.write(bytes(self.rng.integers(0, 256, 16, dtype=np.uint8)))
        self.link.send(name, *fields)

    def text(self, severity, text: str):
        """A STATUSTEXT (what the autopilot tells the operator)."""
        self.statustexts.append(text)
        self._send("statustext", severity, text.encode()[:50])

    def ms(self, now) -> int:
        """Time since boot [ms], as uint32 fields carry it."""
        return int((now - self.boot_time) * 1e3) & 0xFFFFFFFF

    def us(self, now) -> int:
        """Time since boot [µs], wrapped to uint32 (SERVO_OUTPUT_RAW's width)."""
        return int((now - self.boot_time) * 1e6) & 0xFFFFFFFF

    # --- protocol -------------------------------------------------------------------

    def arming_check(self, now) -> str | None:
        """None when arming is allowed, else the reason (a "PreArm:" STATUSTEXT)."""
        return "PreArm: check failed (injected fault)" if self.faults.deny_arming else None

    def mode_check(self, mode, now) -> int:
        """MAV_RESULT of a request to switch to ``mode``."""
        return M.MAV_RESULT_ACCEPTED if mode in self.modes else M.MAV_RESULT_DENIED

    def command(self, message, now) -> int | None:
        """A vehicle-specific COMMAND_LONG; None when not handled."""
        return None

    def setpoint(self, message, now):
        """A vehicle-specific setpoint message."""

    def set_mode(self, mode, now):
        self.mode = mode

    def _handle_command(self, message, now) -> int:
        command = message.command
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if message.param1 != 1:
                self.armed = False
                return M.MAV_RESULT_ACCEPTED
            reason = self.arming_check(now)
            if reason is not None:
                self.text(M.MAV_SEVERITY_CRITICAL, reason)
                return M.MAV_RESULT_DENIED
            if not self.armed:
                self.armed, self.armed_at = True, now
            return M.MAV_RESULT_ACCEPTED
        if command == M.MAV_CMD_DO_SET_MODE:
            mode = custom_mode_from_params(self.autopilot, message.param2, message.param3)
            result = self.mode_check(mode, now)
            if result == M.MAV_RESULT_ACCEPTED:
                self.set_mode(mode, now)
            return result
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(message.param1), message.param2)
        result = self.command(message, now)
        return M.MAV_RESULT_UNSUPPORTED if result is None else result

    def _set_interval(self, message_id, interval_us) -> int:
        kind = M.mavlink_map.get(message_id)
        name = kind.msgname if kind is not None else None
        if name not in self.streams:
            return M.MAV_RESULT_UNSUPPORTED
        if interval_us < 0:
            self.periods[name] = 0.0  # -1: stop the stream
        else:
            self.periods[name] = self.streams[name] if interval_us == 0 else interval_us * 1e-6
        self._due[name] = -np.inf
        return M.MAV_RESULT_ACCEPTED

    def _handle(self, message, now):
        kind = message.get_type()
        if kind == "COMMAND_LONG":
            self._send("command_ack", message.command, self._handle_command(message, now))
        elif kind == "SET_MODE":
            mode = int(message.custom_mode)
            if self.mode_check(mode, now) == M.MAV_RESULT_ACCEPTED:
                self.set_mode(mode, now)
        elif kind == "HEARTBEAT" and message.type == M.MAV_TYPE_GCS:
            self.last_gcs_heartbeat = now
        else:
            self.setpoint(message, now)

    # --- the vehicle ------------------------------------------------------------------

    def integrate(self, dt, now):
        """Advance the vehicle by ``dt`` [s] to ``now``."""
        raise NotImplementedError

    def message(self, name, now) -> tuple:
        """The fields of telemetry message ``name``."""
        raise NotImplementedError

    # --- running --------------------------------------------------------------------

    def reboot(self, downtime: float = 2.0):
        """Go silent for ``downtime`` [s], then come back disarmed in the initial mode."""
        self._silent_until = time.monotonic() + downtime
        self._reboot_pending = True

    def step(self, now: float | None = None):
        """Process messages, advance the vehicle to ``now`` [s], send what is due."""
        now = time.monotonic() if now is None else now
        if now < self._silent_until:
            self.link.poll()  # a rebooting board hears nothing
            return
        if self._reboot_pending:
            self._reboot_pending = False
            self._boot(now)
            self.reset_vehicle()
        for message in self.link.poll():
            self._handle(message, now)
        dt = 0.0 if self._clock is None else now - self._clock
        self._clock = now
        self.integrate(dt, now)
        silent = now - self.last_gcs_heartbeat > GCS_FAILSAFE_TIMEOUT
        failsafe = self.gcs_failsafe_mode is not None and self.mode == self.guided
        if silent and self.armed and failsafe:
            self.mode = self.gcs_failsafe_mode
            self.text(M.MAV_SEVERITY_CRITICAL, "GCS failsafe: no heartbeat from the GCS")
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            armed = M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed
            autopilot = (
                M.MAV_AUTOPILOT_PX4 if self.autopilot == PX4 else M.MAV_AUTOPILOT_ARDUPILOTMEGA
            )
            self._send("heartbeat", self.mav_type, autopilot, base, self.mode, M.MAV_STATE_ACTIVE)
        if self.faults.frozen:
            return
        for name, period in self.periods.items():
            if period > 0 and now >= self._due[name]:
                self._due[name] = max(self._due[name] + period, now)
                self._send(name.lower(), *self.message(name, now))

    def reset_vehicle(self):
        """After a reboot: the vehicle's own state (default: none)."""

    def serve(self, duration=None, period: float = 0.005, *, reboot_at=None, downtime=2.0):
        """Step every ``period`` [s] (wall clock) until ``duration`` [s] or :meth:`stop`;
        with ``reboot_at`` [s], :meth:`reboot` once then (for ``downtime`` [s])."""
        start = time.monotonic()
        end = None if duration is None else start + duration
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            if reboot_at is not None and time.monotonic() - start >= reboot_at:
                self.reboot(downtime)
                reboot_at = None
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


class NavigationBoard(Board):
    """A board with a navigation state: position, velocity and attitude messages.

    The subclass provides :meth:`ned` = (north, east, down, v_n, v_e, v_d, roll,
    pitch, yaw, roll rate, pitch rate, yaw rate) and :meth:`throttle` in [0, 1].
    """

    streams: ClassVar[dict[str, float]] = {
        "LOCAL_POSITION_NED": 0.1,
        "ATTITUDE": 0.1,
        "GLOBAL_POSITION_INT": 0.2,
        "SYS_STATUS": 1.0,
        "SERVO_OUTPUT_RAW": 0.5,
        "ODOMETRY": 0.0,  # available on request (MAV_CMD_SET_MESSAGE_INTERVAL)
    }

    def ned(self) -> np.ndarray:
        raise NotImplementedError

    def throttle(self) -> float:
        raise NotImplementedError

    def message(self, name, now):
        n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r = self.ned()
        ms = self.ms(now)
        if name == "LOCAL_POSITION_NED":
            return (ms, n, e, d, vn, ve, vd)
        if name == "ATTITUDE":
            return (ms, roll, pitch, yaw, p, q, r)
        if name == "ODOMETRY":
            quaternion = euler_to_quaternion(roll, pitch, yaw)
            nan = [float("nan")] * 21
            body = (*rotate_yaw(vn, ve, -yaw), vd)  # velocity in the child frame (body FRD)
            frame, child = M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD
            return (self.us(now), frame, child, n, e, d, quaternion, *body, p, q, r, nan, nan)
        if name == "GLOBAL_POSITION_INT":
            lat = HOME[0] + np.degrees(n / EARTH_RADIUS)
            lon = HOME[1] + np.degrees(e / (EARTH_RADIUS * np.cos(np.radians(HOME[0]))))
            heading = int(np.degrees(yaw) % 360 * 100)
            centi = (int(vn * 100), int(ve * 100), int(vd * 100))
            altitudes = (int((HOME[2] - d) * 1e3), int(-d * 1e3))  # MSL, relative [mm]
            return (ms, int(lat * 1e7), int(lon * 1e7), *altitudes, *centi, heading)
        if name == "SYS_STATUS":
            sensors = M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_GPS
            volts = 16.8 - 1.2 * self.throttle()
            return (sensors, sensors, sensors, 150, int(volts * 1e3), -1, 90, 0, 0, 0, 0, 0, 0)
        if name == "SERVO_OUTPUT_RAW":
            pwm = int(1000 + 1000 * self.throttle()) if self.armed else 1000
            return (self.us(now), 0, pwm, pwm, pwm, pwm, 0, 0, 0, 0)
        raise KeyError(name)


class RoverBoard(NavigationBoard):
    """ArduPilot Rover in GUIDED on a :class:`~modelfirst.systems.plants.Unicycle` (module text)."""

    mav_type = M.MAV_TYPE_GROUND_ROVER
    modes = (ROVER_HOLD, ROVER_GUIDED)
    initial_mode = ROVER_HOLD
    guided = ROVER_GUIDED
    gcs_failsafe_mode = ROVER_HOLD  # FS_GCS_ENABLE = 1 (Hold)

    def __init__(self, url: str, *, robot: Unicycle | None = None, **kwargs):
        self.robot = robot or Unicycle()
        self.reset_vehicle()
        super().__init__(url, **kwargs)

    def reset_vehicle(self):
        self.state = np.zeros(3)
        self.command_value = np.zeros(2)
        self.applied = np.zeros(2)

    def arming_check(self, now):
        if self.mode != ROVER_GUIDED:
            return "PreArm: mode not armable (arm in GUIDED)"
        return super().arming_check(now)

    def setpoint(self, message, now):
        if message.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            if message.coordinate_frame == M.MAV_FRAME_BODY_NED and self.mode == ROVER_GUIDED:
                self.command_value = np.array([message.vx, -message.yaw_rate])  # NED: CW
                self.last_setpoint = now
                self.setpoints += 1

    def integrate(self, dt, now):
        fresh = now - self.last_setpoint <= GUIDED_TIMEOUT
        active = self.armed and self.mode == ROVER_GUIDED and fresh
        self.applied = self.command_value if active else np.zeros(2)
        if dt > 0:
            steps = max(1, int(dt / self.step_size))
            self.state = rk4_step(self.robot, self.state, self.applied, dt, steps)

    def ned(self):
        x, y, theta = self.state
        v, omega = self.applied
        return np.array(
            [x, -y, 0.0, v * np.cos(theta), -v * np.sin(theta), 0.0, 0, 0, -theta, 0, 0, -omega]
        )

    def throttle(self):
        return float(min(abs(self.applied[0]) / 1.0, 1.0))


class CopterBoard(NavigationBoard):
    """A multicopter as ArduPilot Copter or PX4 (``autopilot``; module text)."""

    mav_type = M.MAV_TYPE_QUADROTOR
    climb_rate = 1.0  # ArduPilot take-off climb [m/s]
    ground_disarm_delay = 10.0  # disarm when armed on the ground without taking off [s]

    def __init__(self, url: str, *, autopilot: str = ARDUPILOT, vehicle=None, **kwargs):
        self.autopilot = check_choice("autopilot", autopilot, AUTOPILOTS)
        self.model = vehicle or MulticopterVelocity()
        modes = COPTER_MODES[self.autopilot]
        self.modes, self.initial_mode = modes.valid, modes.initial
        self.guided, self.land_mode, self.hold_mode = modes.guided, modes.land, modes.hold
        # ArduPilot FS_GCS_ENABLE = 5 (Land); PX4's data-link action is off by default
        # (NAV_DLL_ACT = 0): COM_OF_LOSS_T covers OFFBOARD.
        self.gcs_failsafe_mode = None if self.autopilot == PX4 else self.land_mode
        # LAND_SPEED / MPC_LAND_SPEED [m/s]; disarm after touch-down [s] (COM_DISARM_LAND)
        self.land_speed, self.land_disarm_delay = (
            (0.7, 2.0) if self.autopilot == PX4 else (0.5, 1.0)
        )
        self.reset_vehicle()
        super().__init__(url, **kwargs)

    @property
    def vehicle(self) -> Multicopter:
        return self.model.vehicle

    def reset_vehicle(self):
        self.state = np.zeros(9)
        self.reference = np.zeros(4)  # velocity command (world frame) or attitude target
        self.attitude_target = False
        self.takeoff_altitude = None
        self.airborne = False
        self.touchdown = -np.inf
        self.stream_start = -np.inf  # first setpoint of the current unbroken stream
        self.applied = np.array([0.0, 0.0, 0.0, 0.0])  # attitude input actually applied

    @property
    def landed(self) -> bool:
        return self.state[2] <= 1e-3 and not self.airborne

    # --- protocol --------------------------------------------------------------------

    def mode_check(self, mode, now):
        if mode == self.guided and self.autopilot == PX4:
            streaming = now - self.last_setpoint <= 0.5 and now - self.stream_start >= (
                OFFBOARD_PRESTREAM
            )
            if not streaming:
                self.text(
                    M.MAV_SEVERITY_WARNING, "Switching to Offboard is currently not available"
                )
                return M.MAV_RESULT_TEMPORARILY_REJECTED
        return super().mode_check(mode, now)

    def set_mode(self, mode, now):
        if mode != self.mode and mode == self.land_mode:
            self.text(M.MAV_SEVERITY_INFO, "Landing")
        self.mode = mode

    def command(self, message, now):
        if message.command == M.MAV_CMD_NAV_TAKEOFF and self.autopilot == ARDUPILOT:
            if not (self.armed and self.mode == self.guided and self.landed):
                return M.MAV_RESULT_FAILED
            self.takeoff_altitude = float(message.param7)
            self.text(M.MAV_SEVERITY_INFO, f"Takeoff to {self.takeoff_altitude:.1f} m")
            return M.MAV_RESULT_ACCEPTED
        if message.command == M.MAV_CMD_NAV_LAND:
            self.set_mode(self.land_mode, now)
            return M.MAV_RESULT_ACCEPTED
        return None

    def setpoint(self, message, now):
        kind = message.get_type()
        if kind not in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"):
            return
        if now - self.last_setpoint > 0.5:
            self.stream_start = now
        self.last_setpoint = now
        self.setpoints += 1
        if self.airborne and self.mode == self.guided:
            self.takeoff_altitude = None  # a new target ends the take-off, as in GUIDED
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            if message.coordinate_frame == M.MAV_FRAME_BODY_NED:  # body yaw frame
                vn, ve = rotate_yaw(message.vx, message.vy, -self.state[8])
            elif message.coordinate_frame == M.MAV_FRAME_LOCAL_NED:
                vn, ve = message.vx, message.vy
            else:
                return
            velocity = world_to_ned((vn, ve, message.vz))
            self.reference = np.array([*velocity, -message.yaw_rate])
            self.attitude_target = False
        else:
            roll, pitch, _ = quaternion_to_euler(message.q)
            thrust = float(np.clip(message.thrust, 0.0, 1.0)) * self.vehicle.max_thrust
            self.reference = np.array([roll, -pitch, -message.body_yaw_rate, thrust])
            self.attitude_target = True

    # --- the flight logic ------------------------------------------------------------

    def _velocity_reference(self, now) -> np.ndarray | None:
        """Velocity the autopilot flies (world frame + yaw rate); None: attitude target."""
        hold = np.zeros(4)
        if self.mode == self.land_mode:
            return np.array([0.0, 0.0, -self.land_speed, 0.0])
        if self.mode != self.guided:
            return hold
        if self.autopilot == ARDUPILOT and self.takeoff_altitude is not None:
            remaining = self.takeoff_altitude - self.state[2]
            if remaining > 0.02:  # climb, slowing down over the last 1/1.5 m
                return np.array([0.0, 0.0, min(self.climb_rate, 1.5 * remaining), 0.0])
            self.takeoff_altitude = None
        if self.autopilot == ARDUPILOT and not self.airborne:
            return hold  # GUIDED ignores setpoints until it has taken off
        age = now - self.last_setpoint
        if self.autopilot == PX4 and age > OFFBOARD_LOSS_TIMEOUT:
            self.mode = self.hold_mode
            self.text(M.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost, holding")
            return hold
        if age > GUIDED_TIMEOUT:
            return hold
        return None if self.attitude_target else self.reference

    def integrate(self, dt, now):
        if not self.armed:
            self.airborne = False
            self.applied = np.zeros(4)
            if dt > 0 and self.state[2] > 0:  # motors off in the air: it falls
                self.state = rk4_step(self.vehicle, self.state, self.applied, dt, 1)
            self._ground(now)
            return
        velocity = self._velocity_reference(now)
        if velocity is None:  # attitude target: the attitude-level model
            model, u = self.vehicle, self.reference
            self.applied = self.reference
        else:  # the autopilot's velocity loop
            model, u = self.model, velocity
            self.applied = self.model.attitude_command(self.state, velocity)
        if dt > 0:
            self.state = rk4_step(model, self.state, u, dt, max(1, int(dt / self.step_size)))
        self._ground(now)

    def _ground(self, now):
        x = self.state
        weight = self.vehicle.mass * self.vehicle.gravity
        if x[2] > 0.05:
            self.airborne = True
        if x[2] <= 0.0:
            x[2], x[5] = 0.0, max(x[5], 0.0)
            if self.applied[3] <= weight:  # resting on the ground
                x[3:8] = 0.0
                if self.airborne:
                    self.airborne, self.touchdown = False, now
        if self.armed and self.landed:
            landed_for = now - self.touchdown
            if self.mode == self.land_mode and landed_for >= self.land_disarm_delay:
                self.armed = False
                self.text(M.MAV_SEVERITY_INFO, "Land complete, disarmed")
            idle = now - max(self.armed_at, self.touchdown)
            if self.takeoff_altitude is None and idle > self.ground_disarm_delay:
                self.armed = False
                self.text(M.MAV_SEVERITY_INFO, "Disarming motors (no take-off)")

    def ned(self):
        x = self.state
        rates = self.model.vehicle.dynamics(x, self.applied)[6:9] if self.armed else np.zeros(3)
        return np.array(
            [
                *world_to_ned(x[:3]),
                *world_to_ned(x[3:6]),
                x[6],
                -x[7],
                -x[8],
                rates[0],
                -rates[1],
                -rates[2],
            ]
        )

    def throttle(self):
        return float(self.applied[3] / self.vehicle.max_thrust) if self.armed else 0.0


class MotorBoard(Board):
    """A motor board: :class:`~modelfirst.systems.plants.DcMotor` behind a transport delay.

    Takes SET_ACTUATOR_CONTROL_TARGET (group 0, ``controls[0]`` × 12 V), applies
    it ``delay`` [s] later (the board's own latency, what identification should
    find), drops to 0 V when no command came for 0.5 s or when disarmed, and
    reports the speed as NAMED_VALUE_FLOAT ``"omega"`` [rad/s] at 100 Hz.
    Arming needs no mode.
    """

    streams: ClassVar[dict[str, float]] = {"NAMED_VALUE_FLOAT": 0.01, "SYS_STATUS": 1.0}
    u_max = 12.0
    timeout = 0.5

    def __init__(self, url: str, *, motor=None, delay: float = 0.02, **kwargs):
        self.motor = motor or DcMotor()
        self.delay = float(delay)
        self.reset_vehicle()
        super().__init__(url, **kwargs)

    def reset_vehicle(self):
        self.state = np.zeros(1)
        self.applied = np.zeros(1)
        self._queue: list[tuple[float, float]] = []

    def setpoint(self, message, now):
        if message.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and message.group_mlx == 0:
            self._queue.append((now + self.delay, float(message.controls[0]) * self.u_max))
            self.last_setpoint = now
            self.setpoints += 1

    def integrate(self, dt, now):
        while len(self._queue) > 1 and self._queue[1][0] <= now:
            self._queue.pop(0)
        voltage = self._queue[0][1] if self._queue and self._queue[0][0] <= now else 0.0
        if not self.armed or now - self.last_setpoint > self.timeout:
            voltage = 0.0
        self.applied = np.array([voltage])
        if dt > 0:
            self.state = rk4_step(self.motor, self.state, self.applied, dt, max(1, int(dt / 0.002)))

    def message(self, name, now):
        if name == "NAMED_VALUE_FLOAT":
            return (self.ms(now), b"omega", float(self.state[0]))
        volts = int(12000 - 50 * abs(self.applied[0]))
        return (0, 0, 0, 100, volts, -1, 90, 0, 0, 0, 0, 0, 0)


BOARDS = {"rover": RoverBoard, "copter": CopterBoard, "motor": MotorBoard}
"""``modelfirst simboard --vehicle``: the board classes by name."""
