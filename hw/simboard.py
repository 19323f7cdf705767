r"""Simulated autopilot boards: our plants behind the MAVLink protocol, in real time.

:class:`Board` is the protocol every vehicle shares: HEARTBEAT at 1 Hz (the mode in
``custom_mode``), COMMAND_LONG answered by COMMAND_ACK (MAV_CMD_DO_SET_MODE, SET_MODE,
MAV_CMD_COMPONENT_ARM_DISARM with an arming check whose failure comes with a
STATUSTEXT, MAV_CMD_SET_MESSAGE_INTERVAL for every stream the board can produce),
telemetry streams at their default or requested rates, and fault injection
(:class:`Faults`: drop rate, added latency, frozen telemetry, garbage bytes, arming
denial, and :meth:`Board.reboot`). A command is executed when the board has parsed
it (:meth:`Board.step` polls the link), never from a frame read after :meth:`Board.stop`
was called. Vehicles:

* :class:`RoverBoard` — ArduPilot Rover (``Unicycle``): GUIDED (15) takes
  SET_POSITION_TARGET_LOCAL_NED in BODY_NED (forward speed + yaw rate); 3 s
  (GUID_TIMEOUT) after the last one it stops with the WARNING "target not received
  last 3secs, stopping", stays GUIDED and armed, and follows the next setpoint;
  arming only in GUIDED. ``steering="car"``: Ackermann steering, which cannot turn on
  the spot (the yaw rate is limited by the speed, see the class). RTL (11) drives back
  to home and stops there ("Reached destination"), armed.
* :class:`CopterBoard` — a multicopter (``MulticopterVelocity`` /
  ``Multicopter``) as ArduPilot Copter or PX4 (``autopilot``). ArduPilot: GUIDED
  (4), MAV_CMD_NAV_TAKEOFF (armed, landed, in GUIDED) climbs at up to 1 m/s to
  the requested height (slowing down on the way: v_z = min(1, 1.5 Δz)), velocity
  setpoints (LOCAL_NED or BODY_NED) and SET_ATTITUDE_TARGET are obeyed once
  airborne (the first one ends the take-off), hold after 3 s without one (no
  message: ArduPilot Copter sends none), LAND (9) descends at 0.5 m/s, a landed
  vehicle disarms 1 s after touch-down or 10 s after arming without a take-off. PX4:
  OFFBOARD is refused (TEMPORARILY_REJECTED, as PX4's commander does) unless
  setpoints have been streaming at ≥ 2 Hz for 1 s; setpoints are obeyed from the
  ground; after COM_OF_LOSS_T (1 s) without one it leaves OFFBOARD for AUTO.LOITER
  (hold) for good ("Failsafe: offboard signal lost, holding"); AUTO.LAND descends at
  0.7 m/s and disarms 2 s after touch-down. RTL (ArduPilot 6, PX4 AUTO.RTL) climbs to
  ``rtl_altitude`` (or stays higher), flies back over home, descends, lands and
  disarms. The ground is the plane z = 0.
* :class:`MotorBoard` — a ``DcMotor`` behind a transport delay (below).

What the navigation boards (rover, copter) add, each an option (``modelfirst simboard``
has a flag of the same name):

* ``position_delay`` [s] (default 0): the time after boot (and after every reboot)
  before the autopilot has a position estimate. Until then an arming request is
  DENIED with the STATUSTEXT "Arm: Need Position Estimate" (PX4: "Preflight Fail:
  No valid local position estimate"), LOCAL_POSITION_NED, GLOBAL_POSITION_INT and
  ODOMETRY are not streamed (ArduPilot sends no LOCAL_POSITION_NED without an EKF
  origin; its GLOBAL_POSITION_INT would carry a stale fix, which a client must not take
  for a position) and SYS_STATUS reports the GPS unhealthy. Attitude, SYS_STATUS and
  SERVO_OUTPUT_RAW stream from boot; mode changes are accepted (ArduPilot allows any
  mode while disarmed).
* ``gcs_failsafe``: what the autopilot does when GCS heartbeats stop for FS_GCS_TIMEOUT
  (5 s; PX4 COM_DL_LOSS_T, 10 s) while it is armed in its guided mode — rover
  ``"hold"`` (default; FS_ACTION = 2) or ``"rtl"`` (FS_ACTION = 1), copter ``"land"``
  (ArduPilot default; FS_GCS_ENABLE = 5) or ``"rtl"`` (FS_GCS_ENABLE = 1; PX4
  NAV_DLL_ACT = 2, land = 3), or ``"none"`` (disabled; PX4's default, NAV_DLL_ACT = 0).
  It sends the CRITICAL "GCS failsafe: no heartbeat from the GCS" and the WARNING
  "GCS failsafe: switching to HOLD" (RTL, LAND), switches mode (visible in the
  heartbeat) and never goes back to the guided mode by itself.
* ``rtl_altitude`` [m] (copter, default 5; ArduPilot's RTL_ALT is 15 m): the height
  RTL climbs to before it returns.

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
    COPTER_RTL,
    GCS_FAILSAFE_TIMEOUT,
    GUIDED_TIMEOUT,
    OFFBOARD_LOSS_TIMEOUT,
    OFFBOARD_PRESTREAM,
    PX4,
    PX4_RTL,
    ROVER_GUIDED,
    ROVER_HOLD,
    ROVER_RTL,
    M,
    custom_mode_from_params,
    euler_to_quaternion,
    quaternion_to_euler,
    rotate_yaw,
    world_to_ned,
)
from modelfirst.systems.numerics import rk4_step
from modelfirst.systems.plants import Ackermann, DcMotor, Multicopter, MulticopterVelocity, Unicycle
from modelfirst.systems.validation import check_choice, check_positive

HOME = (43.6045, 1.4440, 150.0)  # latitude [deg], longitude [deg], altitude MSL [m]
EARTH_RADIUS = 6_378_137.0

PX4_DATALINK_LOSS_TIMEOUT = 10.0  # PX4 COM_DL_LOSS_T [s]
POSITION_STREAMS = ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ODOMETRY")
STEERINGS = ("skid", "car")
ALTITUDE_REACHED = 0.02  # [m] below a climb's target altitude that ends the climb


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
    modes), ``initial_mode``, ``streams`` (message name -> default period [s]) and,
    for a GCS failsafe, ``guided`` (the mode it watches), ``failsafe_modes`` (action ->
    the mode it switches to) and ``gcs_failsafe`` (the action; ``"none"``: disabled); it
    implements :meth:`message`, :meth:`integrate` and, as needed, :meth:`arming_check`,
    :meth:`mode_check`, :meth:`set_mode`, :meth:`command`, :meth:`setpoint` and
    :meth:`available`.
    """

    mav_type = M.MAV_TYPE_GENERIC
    autopilot = ARDUPILOT
    modes: tuple[int, ...] = (0,)
    initial_mode = 0
    guided: int | None = None  # the mode that takes setpoints
    failsafe_modes: ClassVar[dict[str, int]] = {}  # GCS failsafe action -> mode
    gcs_failsafe = "none"
    gcs_failsafe_timeout = GCS_FAILSAFE_TIMEOUT  # [s] without GCS heartbeat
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
        self._blackout_until = -np.inf
        self._dark = False  # in a blackout: nothing is sent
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
        if self._dark:  # a radio blackout: the STATUSTEXT of a failsafe is lost too
            return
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
        """None when arming is allowed, else the reason (the STATUSTEXT sent)."""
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
        """Switch to ``mode`` (already checked) at ``now`` [s]."""
        self.mode = mode

    def available(self, name, now) -> bool:
        """Whether telemetry stream ``name`` has data to send at ``now`` [s] (default: yes)."""
        return True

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

    def _gcs_failsafe(self, now):
        """The GCS failsafe: armed in the guided mode, no GCS heartbeat for
        ``gcs_failsafe_timeout`` -> the action's mode, for good."""
        mode = self.failsafe_modes.get(self.gcs_failsafe)
        silent = now - self.last_gcs_heartbeat > self.gcs_failsafe_timeout
        if mode is not None and silent and self.armed and self.mode == self.guided:
            self.text(M.MAV_SEVERITY_CRITICAL, "GCS failsafe: no heartbeat from the GCS")
            self.text(
                M.MAV_SEVERITY_WARNING, f"GCS failsafe: switching to {self.gcs_failsafe.upper()}"
            )
            self.set_mode(mode, now)

    # --- the vehicle ------------------------------------------------------------------

    def integrate(self, dt, now):
        """Advance the vehicle by ``dt`` [s] to ``now``."""
        raise NotImplementedError

    def message(self, name, now) -> tuple:
        """The fields of telemetry message ``name``."""
        raise NotImplementedError

    # --- running --------------------------------------------------------------------

    def reboot(self, downtime: float = 2.0, now: float | None = None):
        """Go silent for ``downtime`` [s] from ``now`` [s] (default: the monotonic clock),
        then come back disarmed in the initial mode, as after a power cycle."""
        now = time.monotonic() if now is None else now
        self._silent_until = now + downtime
        self._reboot_pending = True

    def blackout(self, duration: float, now: float | None = None):
        """A radio blackout of ``duration`` [s] from ``now`` [s] (default: the monotonic
        clock): nothing is heard or sent, while the vehicle goes on flying what it was
        told (until its setpoint timeout) and its failsafes run."""
        now = time.monotonic() if now is None else now
        self._blackout_until = now + check_positive("blackout duration", duration)

    def step(self, now: float | None = None):
        """Process messages, advance the vehicle to ``now`` [s], send what is due.
        Once :meth:`stop` has been called, nothing read from the link is executed."""
        now = time.monotonic() if now is None else now
        if now < self._silent_until:
            self.link.poll()  # a rebooting board hears nothing
            return
        if self._reboot_pending:
            self._reboot_pending = False
            self._boot(now)
            self.reset_vehicle()
        messages = self.link.poll()
        if self._stop.is_set():  # asked to stop (while this step waited or read): execute none
            return
        dark = self._dark = now < self._blackout_until  # a blackout: lost both ways
        for message in () if dark else messages:
            self._handle(message, now)
        dt = 0.0 if self._clock is None else now - self._clock
        self._clock = now
        self.integrate(dt, now)
        self._gcs_failsafe(now)
        if dark:
            return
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
                if self.available(name, now):
                    self._send(name.lower(), *self.message(name, now))

    def reset_vehicle(self):
        """After a reboot: the vehicle's own state (default: none)."""

    def serve(
        self,
        duration=None,
        period: float = 0.005,
        *,
        reboot_at=None,
        downtime=2.0,
        blackout_at=None,
        blackout_for=4.5,
    ):
        """Step every ``period`` [s] (wall clock) until ``duration`` [s] or :meth:`stop`;
        with ``reboot_at`` [s], :meth:`reboot` once then (for ``downtime`` [s]); with
        ``blackout_at`` [s], a :meth:`blackout` of ``blackout_for`` [s] once then (the
        default 4.5 s: past a bridge's 4 s link loss; the GCS failsafe, 5 s after the
        last GCS heartbeat heard, may fire too: ``gcs_failsafe="none"`` to keep GUIDED)."""
        start = time.monotonic()
        end = None if duration is None else start + duration
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            if reboot_at is not None and time.monotonic() - start >= reboot_at:
                self.reboot(downtime)
                reboot_at = None
            if blackout_at is not None and time.monotonic() - start >= blackout_at:
                self.blackout(blackout_for)
                blackout_at = None
            self.step()
            self._stop.wait(period)

    def start(self):
        """Serve in a background thread (tests, rehearsal sessions)."""
        self._thread = threading.Thread(target=self.serve, daemon=True)
        self._thread.start()
        return self

    def stop(self):
        """Stop serving (a step under way executes nothing more) and close the link."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.link.close()


class NavigationBoard(Board):
    """A board with a navigation state: position, velocity and attitude messages.

    The subclass provides :meth:`ned` = (north, east, down, v_n, v_e, v_d, roll,
    pitch, yaw, roll rate, pitch rate, yaw rate) and :meth:`throttle` in [0, 1].

    Parameters
    ----------
    url : str
        mavutil connection string the board listens on (``udpin:127.0.0.1:14550``).
    position_delay : float
        [s] after boot (and after each reboot) before the position estimate is valid:
        arming is denied with :attr:`position_text` and the position streams are held
        back until then (module text). Default 0: valid at once.
    gcs_failsafe : str
        The GCS failsafe action: a key of ``failsafe_modes`` or ``"none"`` (module text).
    **kwargs
        :class:`Board`'s (``seed``, ``signing_key``, ``require_signing``, ``faults``).
    """

    streams: ClassVar[dict[str, float]] = {
        "LOCAL_POSITION_NED": 0.1,
        "ATTITUDE": 0.1,
        "GLOBAL_POSITION_INT": 0.2,
        "SYS_STATUS": 1.0,
        "SERVO_OUTPUT_RAW": 0.5,
        "ODOMETRY": 0.0,  # available on request (MAV_CMD_SET_MESSAGE_INTERVAL)
    }
    position_text = "Arm: Need Position Estimate"  # ArduPilot, refusing an arming request

    def __init__(
        self, url: str, *, position_delay: float = 0.0, gcs_failsafe: str = "none", **kwargs
    ):
        self.position_delay = check_positive("position_delay", position_delay, allow_zero=True)
        self.gcs_failsafe = check_choice(
            "gcs_failsafe", gcs_failsafe, (*self.failsafe_modes, "none")
        )
        super().__init__(url, **kwargs)

    def position_ok(self, now) -> bool:
        """Whether the position estimate is valid at ``now`` [s] (``position_delay`` after boot)."""
        return now - self.boot_time >= self.position_delay

    def arming_check(self, now):
        if not self.position_ok(now):
            return self.position_text
        return super().arming_check(now)

    def available(self, name, now):
        return name not in POSITION_STREAMS or self.position_ok(now)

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
            healthy = sensors if self.position_ok(now) else M.MAV_SYS_STATUS_SENSOR_3D_GYRO
            volts = 16.8 - 1.2 * self.throttle()
            return (sensors, sensors, healthy, 150, int(volts * 1e3), -1, 90, 0, 0, 0, 0, 0, 0)
        if name == "SERVO_OUTPUT_RAW":
            pwm = int(1000 + 1000 * self.throttle()) if self.armed else 1000
            return (self.us(now), 0, pwm, pwm, pwm, pwm, 0, 0, 0, 0)
        raise KeyError(name)


class RoverBoard(NavigationBoard):
    r"""ArduPilot Rover in GUIDED on a :class:`~modelfirst.systems.plants.Unicycle` (module text).

    Steering: ``"skid"`` applies the commanded (v, ω) as it is (it turns on the spot).
    ``"car"`` is the :class:`~modelfirst.systems.plants.Ackermann` kinematics,
    :math:`\dot\theta = v \tan\varphi / L` with the steering angle that gives the
    commanded yaw rate, :math:`\varphi = \arctan(L\omega / v)`, clipped to
    :math:`\pm\varphi_{max}`; that is the yaw rate limited by the speed,

    .. math::

        \omega_{applied} = \operatorname{clip}\left(\omega, -\frac{|v|}{R_{min}},
        \frac{|v|}{R_{min}}\right), \qquad R_{min} = \frac{L}{\tan\varphi_{max}},

    integrated on the unicycle (the same path: at v = 0 it does not turn at all).

    RTL drives home (the start position) at :attr:`rtl_speed`: yaw rate
    ``clip(heading_gain · α, ±max_yaw_rate)`` for the bearing α of home in the body
    frame, forward speed ``rtl_speed · max(cos α, 0)`` (skid: it turns on the spot
    towards home) or ``rtl_speed`` (car; while home lies inside the turning circle
    on its side it drives straight on until it can turn onto it); it stops within
    :attr:`rtl_radius` of home for good ("Reached destination"), armed.

    Parameters
    ----------
    url : str
        mavutil connection string the board listens on.
    robot : Unicycle, optional
        The plant (default ``Unicycle()``).
    steering : {"skid", "car"}
        Skid steering (default) or car (Ackermann) steering.
    wheelbase : float
        ``L`` [m] of the car steering (default 0.3).
    steering_max : float
        ``φ_max`` [rad] of the car steering, in (0, π/2) (default π/6 = 30°:
        R_min = 0.3 / tan 30° ≈ 0.52 m).
    gcs_failsafe : {"hold", "rtl", "none"}
        GCS failsafe action (default ``"hold"``: FS_ACTION = 2).
    **kwargs
        :class:`NavigationBoard`'s (``position_delay``, ...) and :class:`Board`'s.
    """

    mav_type = M.MAV_TYPE_GROUND_ROVER
    modes = (ROVER_HOLD, ROVER_RTL, ROVER_GUIDED)
    initial_mode = ROVER_HOLD
    guided = ROVER_GUIDED
    failsafe_modes: ClassVar[dict[str, int]] = {"hold": ROVER_HOLD, "rtl": ROVER_RTL}
    rtl_speed = 0.5  # [m/s] (ArduPilot RTL_SPEED = 0 uses WP_SPEED, 2 m/s: a larger rover)
    rtl_radius = 0.2  # [m] home reached (ArduPilot WP_RADIUS, 2 m by default)
    heading_gain = 2.0  # [1/s] RTL yaw rate per radian of bearing error
    max_yaw_rate = 1.0  # [rad/s] in RTL

    def __init__(
        self,
        url: str,
        *,
        robot: Unicycle | None = None,
        steering: str = "skid",
        wheelbase: float = 0.3,
        steering_max: float = np.pi / 6,
        gcs_failsafe: str = "hold",
        **kwargs,
    ):
        self.robot = robot or Unicycle()
        car = Ackermann(wheelbase=wheelbase, steering_max=steering_max)  # validates both
        self.car = car if check_choice("steering", steering, STEERINGS) == "car" else None
        self.reset_vehicle()
        super().__init__(url, gcs_failsafe=gcs_failsafe, **kwargs)

    def reset_vehicle(self):
        self.state = np.zeros(3)
        self.command_value = np.zeros(2)  # the last GUIDED setpoint (v, ω)
        self.have_target = False  # a GUIDED setpoint younger than GUID_TIMEOUT
        self.home_reached = False  # RTL: home reached, stopped for good
        self.applied = np.zeros(2)

    def arming_check(self, now):
        if self.mode != ROVER_GUIDED:
            return "PreArm: mode not armable (arm in GUIDED)"
        return super().arming_check(now)

    def set_mode(self, mode, now):
        if mode != self.mode:  # GUIDED starts stopped, RTL starts its return
            self.have_target = self.home_reached = False
        super().set_mode(mode, now)

    def setpoint(self, message, now):
        if message.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            if message.coordinate_frame == M.MAV_FRAME_BODY_NED and self.mode == ROVER_GUIDED:
                self.command_value = np.array([message.vx, -message.yaw_rate])  # NED: CW
                self.have_target = True
                self.last_setpoint = now
                self.setpoints += 1

    def steer(self, command) -> np.ndarray:
        """The (v [m/s], ω [rad/s]) the wheels give for a commanded (v, ω) (class text)."""
        if self.car is None:
            return np.asarray(command, float)
        v, omega = command
        return np.array([v, self.car.limit_yaw_rate(v, omega)])

    def _return_to_launch(self) -> np.ndarray:
        """RTL's (v, ω) towards home (class text)."""
        x, y, theta = self.state
        if not self.home_reached and np.hypot(x, y) < self.rtl_radius:
            self.home_reached = True
            self.text(M.MAV_SEVERITY_INFO, "Reached destination")
        if self.home_reached:
            return np.zeros(2)
        c, s = np.cos(theta), np.sin(theta)
        ahead, left = -c * x - s * y, s * x - c * y  # home in the body frame [m]
        bearing = np.arctan2(left, ahead)
        omega = np.clip(self.heading_gain * bearing, -self.max_yaw_rate, self.max_yaw_rate)
        if self.car is None:
            return np.array([self.rtl_speed * max(np.cos(bearing), 0.0), omega])
        radius = self.car.min_turning_radius
        unreachable = ahead**2 + (abs(left) - radius) ** 2 < radius**2  # inside the circle
        return np.array([self.rtl_speed, 0.0 if unreachable else omega])

    def _command(self, now) -> np.ndarray:
        """The (v, ω) the autopilot asks for in its current mode."""
        stale = now - self.last_setpoint > GUIDED_TIMEOUT
        if self.mode == ROVER_GUIDED and self.have_target and stale:
            self.have_target = False
            self.text(M.MAV_SEVERITY_WARNING, "target not received last 3secs, stopping")
        if not self.armed:
            return np.zeros(2)
        if self.mode == ROVER_RTL:
            return self._return_to_launch()
        if self.mode == ROVER_GUIDED and self.have_target:
            return self.command_value
        return np.zeros(2)

    def integrate(self, dt, now):
        self.applied = self.steer(self._command(now))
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
    """A multicopter as ArduPilot Copter or PX4 (``autopilot``; module text).

    RTL (the GCS failsafe's ``"rtl"``, or requested): below ``rtl_altitude`` and away
    from home it first climbs vertically (the take-off law, v_z = min(1, 1.5 Δz)), then
    flies back over home (the start position) at up to :attr:`rtl_speed` (velocity
    = home offset × 1/s, capped) at that altitude (or its own, if higher), and once
    within :attr:`rtl_radius` of home descends at the landing speed, holding over home,
    lands and disarms as LAND does. No loiter over home (ArduPilot's RTL_LOIT_TIME).

    Parameters
    ----------
    url : str
        mavutil connection string the board listens on.
    autopilot : {"ardupilot", "px4"}
        Whose protocol and modes (module text).
    vehicle : MulticopterVelocity, optional
        The plant (default ``MulticopterVelocity()``).
    gcs_failsafe : {"land", "rtl", "none"}, optional
        GCS failsafe action; default the autopilot's: ``"land"`` for ArduPilot,
        ``"none"`` for PX4 (NAV_DLL_ACT = 0; COM_OF_LOSS_T covers OFFBOARD).
    rtl_altitude : float
        [m] above home that RTL climbs to before returning (default 5; ArduPilot
        RTL_ALT is 15 m, PX4 RTL_RETURN_ALT 60 m).
    **kwargs
        :class:`NavigationBoard`'s (``position_delay``, ...) and :class:`Board`'s.
    """

    mav_type = M.MAV_TYPE_QUADROTOR
    climb_rate = 1.0  # ArduPilot take-off climb [m/s]
    ground_disarm_delay = 10.0  # disarm when armed on the ground without taking off [s]
    rtl_speed = 2.0  # [m/s] RTL's return speed (ArduPilot WPNAV_SPEED is 10 m/s)
    rtl_radius = 0.1  # [m] over home: RTL descends

    def __init__(
        self,
        url: str,
        *,
        autopilot: str = ARDUPILOT,
        vehicle=None,
        gcs_failsafe: str | None = None,
        rtl_altitude: float = 5.0,
        **kwargs,
    ):
        self.autopilot = check_choice("autopilot", autopilot, AUTOPILOTS)
        self.model = vehicle or MulticopterVelocity()
        px4 = self.autopilot == PX4
        modes = COPTER_MODES[self.autopilot]
        self.rtl_mode = PX4_RTL if px4 else COPTER_RTL
        self.modes, self.initial_mode = (*modes.valid, self.rtl_mode), modes.initial
        self.guided, self.land_mode, self.hold_mode = modes.guided, modes.land, modes.hold
        self.failsafe_modes = {"land": self.land_mode, "rtl": self.rtl_mode}
        self.gcs_failsafe_timeout = PX4_DATALINK_LOSS_TIMEOUT if px4 else GCS_FAILSAFE_TIMEOUT
        if px4:
            self.position_text = "Preflight Fail: No valid local position estimate"
        self.rtl_altitude = check_positive("rtl_altitude", rtl_altitude)
        # LAND_SPEED / MPC_LAND_SPEED [m/s]; disarm after touch-down [s] (COM_DISARM_LAND)
        self.land_speed, self.land_disarm_delay = (0.7, 2.0) if px4 else (0.5, 1.0)
        self.reset_vehicle()
        if gcs_failsafe is None:
            gcs_failsafe = "none" if px4 else "land"
        super().__init__(url, gcs_failsafe=gcs_failsafe, **kwargs)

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
        self.over_home = False  # RTL: over home, descending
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
        if mode != self.mode:
            self.over_home = False  # an RTL starts with its return
            if mode == self.land_mode:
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

    def _climb_speed(self, altitude) -> float:
        """[m/s] up towards ``altitude`` [m]: min(climb_rate, 1.5 Δz), 0 above it."""
        return float(np.clip(1.5 * (altitude - self.state[2]), 0.0, self.climb_rate))

    def _return_to_launch(self) -> np.ndarray:
        """RTL's velocity (world frame + yaw rate; class text)."""
        offset = -self.state[:2]  # to home, the origin [m]
        distance = float(np.hypot(*offset))
        self.over_home = self.over_home or distance <= self.rtl_radius
        if self.over_home:
            return np.array([*offset, -self.land_speed, 0.0])  # descend, holding over home
        climb = self._climb_speed(self.rtl_altitude)
        if self.rtl_altitude - self.state[2] > ALTITUDE_REACHED:
            return np.array([0.0, 0.0, climb, 0.0])
        horizontal = offset * min(1.0, self.rtl_speed / distance)
        return np.array([*horizontal, climb, 0.0])

    def _velocity_reference(self, now) -> np.ndarray | None:
        """Velocity the autopilot flies (world frame + yaw rate); None: attitude target."""
        hold = np.zeros(4)
        if self.mode == self.land_mode:
            return np.array([0.0, 0.0, -self.land_speed, 0.0])
        if self.mode == self.rtl_mode:
            return self._return_to_launch()
        if self.mode != self.guided:
            return hold
        if self.autopilot == ARDUPILOT and self.takeoff_altitude is not None:
            if self.takeoff_altitude - self.state[2] > ALTITUDE_REACHED:
                return np.array([0.0, 0.0, self._climb_speed(self.takeoff_altitude), 0.0])
            self.takeoff_altitude = None
        if self.autopilot == ARDUPILOT and not self.airborne:
            return hold  # GUIDED ignores setpoints until it has taken off
        age = now - self.last_setpoint
        if self.autopilot == PX4 and age > OFFBOARD_LOSS_TIMEOUT:
            self.set_mode(self.hold_mode, now)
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
            landing = self.mode in (self.land_mode, self.rtl_mode)
            if landing and landed_for >= self.land_disarm_delay:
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
