r"""Limits on a command before the motors: saturation and Nav2's velocity smoother.

* :func:`MakeCommandSaturation` — Drake's ``Saturation`` (constant box limits) inside a
  small Diagram whose ports are named ``command`` → ``command``.
* :class:`VelocitySmoother` — velocity, acceleration and deadband limits per axis, with
  Nav2's ``velocity_smoother`` parameter names and rules (:class:`VelocitySmootherConfig`);
  the rate-limit law itself is the function :func:`smooth_step`.

Course notes (L21, §04 Sécurité, "Limitation"): saturer vitesses, accélérations, couples
avant les moteurs — velocity_smoother, rampe de PWM.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Saturation

from modelfirst.systems.validation import check_choice, check_positive, check_vector

FEEDBACKS = ("OPEN_LOOP", "CLOSED_LOOP")


def MakeCommandSaturation(lower, upper, *, name: str = "saturation") -> Diagram:
    r"""Drake's ``Saturation`` with the command vocabulary: input ``command``, output
    ``command``, :math:`y_i = \min(\max(u_i, l_i), h_i)`.

    .. pydrake_system::

        name: MakeCommandSaturation
        input_ports:
        - command
        output_ports:
        - command

    Parameters
    ----------
    lower, upper : array (n,)
        Limits per axis, in the command's units (e.g. ``(v [m/s], ω [rad/s])``);
        ``lower ≤ upper``, finite.
    name : str
        Name of the Diagram (and of the Saturation inside it).

    Drake's block has no status: a NaN element passes through unchanged (what
    ``std::clamp`` does with NaN); put a :class:`VelocitySmoother` or a
    :class:`~modelfirst.systems.safety.watchdog.CommandWatchdog` after it where NaN can
    occur. No state: the output follows the input without delay.

    Example
    -------
    >>> limit = MakeCommandSaturation([-0.5, -2.0], [0.5, 2.0])
    >>> context = limit.CreateDefaultContext()
    >>> _ = limit.GetInputPort("command").FixValue(context, [0.8, -3.0])
    >>> limit.GetOutputPort("command").Eval(context).tolist()
    [0.5, -2.0]
    """
    lower = check_vector("lower", np.atleast_1d(lower))
    upper = check_vector("upper", np.atleast_1d(upper), lower.size)
    if np.any(lower > upper):
        raise ValueError(f"lower must be <= upper per axis; found lower {lower}, upper {upper}")
    builder = DiagramBuilder()
    saturation = builder.AddNamedSystem(name, Saturation(lower, upper))
    builder.ExportInput(saturation.get_input_port(), "command")
    builder.ExportOutput(saturation.get_output_port(), "command")
    diagram = builder.Build()
    diagram.set_name(name)
    return diagram


class SmootherStatus(enum.IntEnum):
    """Value of :class:`VelocitySmoother`'s ``status`` port (the last update)."""

    OK = 0  # output = command
    LIMITED = 1  # a velocity bound, the rate limit or the deadband changed the command
    TIMEOUT = 2  # stale command (stamp older than velocity_timeout, or NaN): ramp to zero
    INVALID_INPUT = 3  # non-finite command or measured velocity: decelerate to zero


def _per_axis(name, value, size=None) -> tuple:
    array = np.atleast_1d(np.asarray(value, dtype=float))
    return tuple(float(v) for v in check_vector(name, array, size))


@dataclass(frozen=True)
class VelocitySmootherConfig:
    r"""Limits of a :class:`VelocitySmoother`, Nav2's parameter names, one value per axis
    (``(v [m/s], ω [rad/s])`` for a mobile base; any number of axes, e.g.
    ``(vx, vy, ω)``, as long as every field has the same length).

    Parameters
    ----------
    max_velocity, min_velocity : per axis
        Velocity bounds [axis unit]; the command is clamped to them first.
        Defaults (0.5 m/s, 2.5 rad/s) and (−0.5, −2.5): Nav2's, without its y axis.
    max_accel : per axis, > 0
        Largest rate of change [unit/s] while the speed magnitude grows (Nav2: 2.5, 3.2).
    max_decel : per axis, < 0
        Nav2's sign convention: negative, the largest rate of change [unit/s] while the
        speed magnitude shrinks or the sign changes (Nav2: −2.5, −3.2).
    deadband_velocity : per axis, ≥ 0
        An output with :math:`|u_i| <` deadband is sent as 0 (the internal state keeps
        the undeadbanded value, Nav2's fix of its "stuck at zero" bug, PR #3690).
    feedback : {"OPEN_LOOP", "CLOSED_LOOP"}
        The current velocity the limits start from: the last output (before the
        deadband) or the measured ``velocity`` input.
    velocity_timeout : float
        [s]; a command whose ``stamp`` is older than this is stale: the target becomes
        zero (ramp down at ``max_decel``, then hold zero).
    scale_velocities : bool
        Scale every axis's change by the most restrictive axis's factor, so the change
        keeps the commanded direction (from rest: the commanded curvature ω/v).
    """

    max_velocity: tuple = (0.5, 2.5)
    min_velocity: tuple = (-0.5, -2.5)
    max_accel: tuple = (2.5, 3.2)
    max_decel: tuple = (-2.5, -3.2)
    deadband_velocity: tuple = (0.0, 0.0)
    feedback: str = "OPEN_LOOP"
    velocity_timeout: float = 1.0
    scale_velocities: bool = False

    def __post_init__(self):
        size = len(_per_axis("max_velocity", self.max_velocity))
        for name in ("max_velocity", "min_velocity", "max_accel", "max_decel"):
            object.__setattr__(self, name, _per_axis(name, getattr(self, name), size))
        deadband = np.broadcast_to(np.asarray(self.deadband_velocity, float), (size,))
        object.__setattr__(self, "deadband_velocity", _per_axis("deadband_velocity", deadband))
        if np.any(np.array(self.min_velocity) > np.array(self.max_velocity)):
            raise ValueError(
                f"min_velocity must be <= max_velocity per axis; found {self.min_velocity} "
                f"and {self.max_velocity}"
            )
        if np.any(np.array(self.max_accel) <= 0):
            raise ValueError(f"max_accel must be > 0 per axis; found {self.max_accel}")
        if np.any(np.array(self.max_decel) >= 0):
            raise ValueError(
                "max_decel must be < 0 per axis (Nav2's sign convention: a deceleration is "
                f"negative); found {self.max_decel}"
            )
        if np.any(np.array(self.deadband_velocity) < 0):
            raise ValueError(
                f"deadband_velocity must be >= 0 per axis; found {self.deadband_velocity}"
            )
        check_choice("feedback", self.feedback, FEEDBACKS)
        check_positive("velocity_timeout", self.velocity_timeout, allow_inf=True)
        if not isinstance(self.scale_velocities, bool | np.bool_):
            raise TypeError(
                f"scale_velocities must be a bool; found {type(self.scale_velocities).__name__}"
            )
        # For smooth_step (not fields): lower, upper, accel band rate, decel rate per axis.
        limits = (self.min_velocity, self.max_velocity, self.max_accel, self.max_decel)
        lists = tuple([float(v) for v in axis] for axis in limits)
        object.__setattr__(self, "_lists", (*lists[:3], [-v for v in lists[3]]))

    @property
    def size(self) -> int:
        """Number of axes."""
        return len(self.max_velocity)


def smooth_step(current, target, config: VelocitySmootherConfig, period: float):
    r"""One smoother step: the next velocity (before the deadband) from ``current``
    towards ``target`` (both (n,)), Nav2's rules.

    .. math::

        u^\star = \mathrm{clip}(u_{cmd}, v_{min}, v_{max}),\qquad
        \Delta_i = u^\star_i - c_i,\qquad
        b_i = \begin{cases} a_i T & |u^\star_i| \ge |c_i| \text{ and } u^\star_i c_i \ge 0
              \ \text{(accelerating)}\\ |d_i| T & \text{otherwise (decelerating, or
              crossing zero)}\end{cases}

        u_i = c_i + \mathrm{clip}(\eta\,\Delta_i, -b_i, b_i),\qquad
        \eta = \min\Big(1, \min_{|\Delta_i| > b_i} b_i / |\Delta_i|\Big)
        \ \text{with scale\_velocities, else } 1

    (``a`` = max_accel, ``d`` = max_decel, T = ``period``). A step that crosses zero is
    limited by the deceleration for the whole period (Nav2's rule). Returns
    ``(u, limited)``: ``limited`` is True when a bound or the rate limit changed the
    command. ``current`` and ``target`` are finite.
    """
    lower, upper, accel, decel = config._lists
    current = np.asarray(current, float).ravel().tolist()
    target = np.asarray(target, float).ravel().tolist()
    # On floats, axis by axis (a step costs a few µs, not a chain of numpy calls).
    clamped, delta, band = [], [], []
    for t, c, lo, hi, a, d in zip(target, current, lower, upper, accel, decel, strict=True):
        u = t if t > lo else lo  # np.minimum(np.maximum(t, lo), hi), signed zeros too
        u = u if u < hi else hi
        clamped.append(u)
        delta.append(u - c)
        band.append((a if (abs(u) >= abs(c) and u * c >= 0.0) else d) * period)
    eta = 1.0
    if config.scale_velocities:
        ratios = [b / abs(e) for e, b in zip(delta, band, strict=True) if abs(e) > b]
        eta = min(ratios, default=1.0)
    out, limited = [], False
    for t, u, c, e, b in zip(target, clamped, current, delta, band, strict=True):
        step = eta * e
        step = step if step > -b else -b
        step = step if step < b else b
        out.append(c + step)
        limited = limited or u != t or step != e
    return np.array(out), limited


class VelocitySmoother(LeafSystem):
    r"""Nav2's velocity smoother: velocity, acceleration and deadband limits per axis.

    .. pydrake_system::

        name: VelocitySmoother
        input_ports:
        - command
        - stamp (optional)
        - velocity (optional)
        output_ports:
        - command
        - status

    Every ``period`` [s] the ``command`` (n; ``(v [m/s], ω [rad/s])`` by default) is
    clamped to the velocity bounds, rate limited from the current velocity and
    deadbanded (:func:`smooth_step`, :class:`VelocitySmootherConfig`); the output is held
    until the next update (one sample of delay, as every discrete block here).

    Ports
    -----
    command : (n,)
        The requested velocity.
    stamp : (1,), optional
        Time [s] the command was issued (a :class:`~modelfirst.systems.safety.watchdog.
        CommandStamp`, or a hardware receiver). Stale when
        :math:`t - \text{stamp} > \text{velocity\_timeout}` or NaN (never received): the
        target becomes zero — a ramp down at ``max_decel``, then zero held (where Nav2
        stops publishing) — and status TIMEOUT. Unconnected: the command is always
        fresh. A stamp from a discrete block updating at the same instants is read one
        period old.
    velocity : (n,), optional
        The measured velocity, the current velocity in ``CLOSED_LOOP`` (ignored in
        ``OPEN_LOOP``).
    command (output) : (n,)
        The smoothed velocity.
    status : (1,)
        A :class:`SmootherStatus` (INVALID_INPUT > TIMEOUT > LIMITED > OK).

    .. math::

        u_{k+1} = c_k + \mathrm{clip}(\eta\,(u^\star_k - c_k), -b_k, b_k),\qquad
        c_k = u_k\ (\text{OPEN\_LOOP})\ \text{or}\ \hat v_k\ (\text{CLOSED\_LOOP})

    A non-finite command (or, in CLOSED_LOOP, a non-finite or unconnected ``velocity``)
    decelerates every axis to zero at ``max_decel`` from the last output, status
    INVALID_INPUT. The last output (before the deadband) lives in the context's discrete
    state; the initial output is zero (a robot at rest).

    References
    ----------
    Nav2 ``nav2_velocity_smoother`` (S. Macenski), its configuration guide, and its fixes
    for reverse motion (issue #3526) and the open-loop deadband (#3699, PR #3690);
    course notes L21 §04 (Limitation).

    Example
    -------
    >>> from pydrake.systems.analysis import Simulator
    >>> smoother = VelocitySmoother(VelocitySmootherConfig(max_accel=(1.0, 2.0)), period=1 / 16)
    >>> simulator = Simulator(smoother)
    >>> context = simulator.get_mutable_context()
    >>> _ = smoother.GetInputPort("command").FixValue(context, [0.5, 0.0])
    >>> _ = simulator.AdvanceTo(0.25)  # updates at 0, 1/16, 2/16, 3/16: +1/16 m/s each
    >>> smoother.GetOutputPort("command").Eval(context).tolist()
    [0.25, 0.0]
    """

    def __init__(self, config: VelocitySmootherConfig | None = None, *, period: float = 1 / 64):
        super().__init__()
        config = VelocitySmootherConfig() if config is None else config
        if not isinstance(config, VelocitySmootherConfig):
            raise TypeError(
                f"config must be a VelocitySmootherConfig; found {type(config).__name__}"
            )
        self.config = config
        self.period = check_positive("period", period)
        n = config.size
        self._deadband = np.array(config.deadband_velocity)
        self._deadband_list = list(config.deadband_velocity)
        self._zeros = [0.0] * n
        self._command = self.DeclareVectorInputPort("command", n)
        self._stamp = self.DeclareVectorInputPort("stamp", 1)
        self._velocity = self.DeclareVectorInputPort("velocity", n)
        self._current = self.DeclareDiscreteState(n)  # last output, before the deadband
        self._output = self.DeclareDiscreteState(n)
        self._status = self.DeclareDiscreteState(BasicVector([float(SmootherStatus.OK)]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._output)
        self.DeclareStateOutputPort("status", self._status)

    def _update(self, context, state):
        config = self.config
        command = self._command.Eval(context).tolist()
        last = context.get_discrete_state(self._current).get_value().tolist()
        current = last
        status = SmootherStatus.OK
        valid = all(map(math.isfinite, command))
        if config.feedback == "CLOSED_LOOP":
            measured = self._velocity.Eval(context) if self._velocity.HasValue(context) else None
            if measured is None or not all(map(math.isfinite, measured.tolist())):
                valid = False  # decelerate from the last output
            else:
                current = measured.tolist()
        if not valid:
            target, status = self._zeros, SmootherStatus.INVALID_INPUT
            current = last
        elif self._stamp.HasValue(context):
            age = context.get_time() - self._stamp.Eval(context)[0]
            if not age <= config.velocity_timeout:  # NaN stamp: never received
                target, status = self._zeros, SmootherStatus.TIMEOUT
            else:
                target = command
        else:
            target = command
        out, limited = smooth_step(current, target, config, self.period)
        out = out.tolist()
        sent = [0.0 if abs(u) < b else u for u, b in zip(out, self._deadband_list, strict=True)]
        if status == SmootherStatus.OK and (limited or sent != out):
            status = SmootherStatus.LIMITED
        state.get_mutable_discrete_state(self._current).set_value(out)
        state.get_mutable_discrete_state(self._output).set_value(sent)
        state.get_mutable_discrete_state(self._status).set_value([float(status)])


__all__ = [
    "FEEDBACKS",
    "MakeCommandSaturation",
    "SmootherStatus",
    "VelocitySmoother",
    "VelocitySmootherConfig",
    "smooth_step",
]
