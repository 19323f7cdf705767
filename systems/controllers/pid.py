"""PID controllers with anti-windup, derivative on measurement and a derivative filter.

One law (:func:`pid_terms`), two blocks: :class:`Pid` (continuous time) and
:class:`DiscretePid` (sampled, backward-Euler integral). Both support
scalar conversion to ``AutoDiffXd`` so a loop containing them can be
linearised (``modelfirst.analysis.linear.linearize``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from modelfirst.systems.numerics import clip, is_float_array
from modelfirst.systems.validation import check_choice, check_positive


class ControllerStatus(enum.IntEnum):
    """Value of a controller's ``status`` output port."""

    OK = 0
    SATURATED = 1
    INVALID_INPUT = 2  # non-finite reference or measurement: safe output (0) applied


@dataclass(frozen=True)
class PidConfig:
    r"""Gains and options of a PID, in continuous-time units.

    .. math::

        u = \mathrm{sat}\Big(K_p e + I + K_d\,\dot d_f\Big),\qquad
        \dot I = K_i e + K_b (u - u_{unsat})\ \text{(back-calculation)}

    with ``e = r − y``; ``d`` is ``−y`` (derivative on measurement: no kick on
    a reference step) or ``e``, low-pass filtered with time constant ``T_f``.
    Clamping stops the integral while the output is saturated and the error
    pushes further into saturation; the stop is blended over ``clamping_band``
    (control units) beyond the limit, so the continuous-time law is Lipschitz
    and the integrator does not chatter on the saturation boundary.

    Parameters
    ----------
    kp : float
        Proportional gain [control / error].
    ki : float
        Integral gain [control / (error·s)].
    kd : float
        Derivative gain [control·s / error].
    u_min, u_max : float
        Output limits (±inf: none).
    anti_windup : {"clamping", "back-calculation", "none"}
    back_calculation_gain : float
        ``K_b`` [1/s] for back-calculation.
    clamping_band : float
        Width [control units] over which clamping fades the integral out.
    derivative_on : {"measurement", "error"}
    derivative_filter : float
        ``T_f`` [s] of the first-order derivative filter (> 0).
    integral_limit : float
        Bound on |∫e dt| [error·s] (inf: none), as in the course's exercise 3.
    """

    kp: float = 1.0
    ki: float = 0.0
    kd: float = 0.0
    u_min: float = -np.inf
    u_max: float = np.inf
    anti_windup: str = "clamping"
    back_calculation_gain: float = 1.0
    clamping_band: float = 1e-3
    derivative_on: str = "measurement"
    derivative_filter: float = 0.01
    integral_limit: float = np.inf

    def __post_init__(self):
        for name in ("kp", "ki", "kd"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite; found {value}")
        if not self.u_min < self.u_max:
            raise ValueError(f"u_min must be < u_max; found {self.u_min} and {self.u_max}")
        check_choice("anti_windup", self.anti_windup, ("clamping", "back-calculation", "none"))
        check_choice("derivative_on", self.derivative_on, ("measurement", "error"))
        check_positive("back_calculation_gain", self.back_calculation_gain)
        check_positive("clamping_band", self.clamping_band)
        check_positive("derivative_filter", self.derivative_filter)
        check_positive("integral_limit", self.integral_limit, allow_inf=True)


def pid_terms(config: PidConfig, error, integral, derivative):
    """(u_unsat, u) from the error, the integral ∫e dt and the filtered derivative."""
    u_unsat = config.kp * error + config.ki * integral + config.kd * derivative
    return u_unsat, clip(u_unsat, config.u_min, config.u_max)


def integral_rate(config: PidConfig, error, u_unsat, u):
    """d/dt ∫e dt with the configured anti-windup (works for float and AutoDiffXd)."""
    if config.anti_windup == "back-calculation" and config.ki != 0:
        return error + config.back_calculation_gain * (u - u_unsat) / config.ki
    if config.anti_windup == "clamping":
        band = config.clamping_band
        if error * config.ki > 0:
            return error * (1.0 - clip((u_unsat - config.u_max) / band, 0.0, 1.0))
        if error * config.ki < 0:
            return error * (1.0 - clip((config.u_min - u_unsat) / band, 0.0, 1.0))
    return error


def _status(u_unsat, u) -> float:
    return float(ControllerStatus.SATURATED if u != u_unsat else ControllerStatus.OK)


def _declare_pid_ports(system):
    system._reference = system.DeclareVectorInputPort("reference", 1)
    system._measurement = system.DeclareVectorInputPort("measurement", 1)


def _read(system, context):
    """(r, y, valid): non-finite float inputs are reported invalid (and read as 0)."""
    r = system._reference.Eval(context)[0]
    y = system._measurement.Eval(context)[0]
    valid = not is_float_array([r, y]) or bool(np.isfinite(r) and np.isfinite(y))
    return (r, y, True) if valid else (0.0, 0.0, False)


def _layout(config: PidConfig, derivative_size: int) -> dict[str, slice]:
    """State slices: the integral only when ki != 0, the derivative part only when kd != 0."""
    layout, n = {}, 0
    if config.ki != 0:
        layout["integral"], n = slice(n, n + 1), n + 1
    if config.kd != 0:
        layout["derivative"], n = slice(n, n + derivative_size), n + derivative_size
    return layout


def _num_states(layout) -> int:
    return max((part.stop for part in layout.values()), default=0)


def _operating_state(system, inputs, control, derivative_part):
    """The state a PID holds while running steadily at the operating point.

    ``inputs`` maps port names to values (``reference``, ``measurement``; a
    missing one reads 0); ``control`` [control units] is the output it holds
    there (None: the integral is 0). The derivative part is
    ``derivative_part(signal)`` for the derivative input ``signal``.
    """
    config, layout = system.config, system._layout
    r = float(np.asarray(inputs.get("reference", 0.0), float).reshape(-1)[0])
    y = float(np.asarray(inputs.get("measurement", 0.0), float).reshape(-1)[0])
    if not (np.isfinite(r) and np.isfinite(y)):
        raise ValueError(
            f"the operating point must be finite; found reference {r}, measurement {y}"
        )
    error = r - y
    x = np.zeros(_num_states(layout))
    if "integral" in layout:
        integral = 0.0
        if control is not None:
            u = float(np.asarray(control, float).reshape(-1)[0])
            integral = (u - config.kp * error) / config.ki
        limit = config.integral_limit
        x[layout["integral"]] = float(np.clip(integral, -limit, limit))
    if "derivative" in layout:
        signal = -y if config.derivative_on == "measurement" else error
        x[layout["derivative"]] = derivative_part(signal)
    return x


@TemplateSystem.define("Pid_", T_list=(float, AutoDiffXd))
def Pid_(T):
    class Impl(LeafSystem_[T]):
        """Continuous-time PID.

        .. pydrake_system::

            name: Pid
            input_ports:
            - reference
            - measurement
            output_ports:
            - control
            - status

        State: ``∫e dt`` (only when ki ≠ 0) and the derivative-filter state
        (only when kd ≠ 0), so a P or PI controller has no hidden modes.
        ``status`` is a :class:`ControllerStatus`. On a non-finite input the
        output is 0 and the states are frozen.
        """

        def _construct(self, config=PidConfig(), converter=None):
            LeafSystem_[T].__init__(self, converter)
            if not isinstance(config, PidConfig):
                raise TypeError(f"config must be a PidConfig; found {type(config).__name__}")
            self.config = config
            self._layout = _layout(config, 1)
            _declare_pid_ports(self)
            if self._layout:
                self.DeclareContinuousState(_num_states(self._layout))
            self.DeclareVectorOutputPort("control", 1, self._calc_control)
            self.DeclareVectorOutputPort("status", 1, self._calc_status)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.config, converter=converter)

        def operating_state(self, inputs, control=None) -> np.ndarray:
            """The running state at an operating point (for linearisation).

            ``inputs``: {"reference": r, "measurement": y}; ``control``: the
            output u held there. The integral is the one giving u (0 without
            ``control``), the derivative filter has settled on its input.
            """
            return _operating_state(self, inputs, control, lambda signal: [signal])

        def _terms(self, context):
            r, y, valid = _read(self, context)
            x = context.get_continuous_state_vector().CopyToVector()
            cfg, error = self.config, r - y
            integral = x[self._layout["integral"]][0] if "integral" in self._layout else 0.0
            derivative = 0.0
            if "derivative" in self._layout:
                signal = -y if cfg.derivative_on == "measurement" else error
                derivative = (signal - x[self._layout["derivative"]][0]) / cfg.derivative_filter
            u_unsat, u = pid_terms(cfg, error, integral, derivative)
            return valid, error, derivative, u_unsat, u

        def DoCalcTimeDerivatives(self, context, derivatives):
            valid, error, derivative, u_unsat, u = self._terms(context)
            rates = np.zeros(_num_states(self._layout), dtype=object)
            if "integral" in self._layout:
                rates[self._layout["integral"]] = integral_rate(self.config, error, u_unsat, u)
            if "derivative" in self._layout:
                rates[self._layout["derivative"]] = derivative
            if not valid:
                rates = np.zeros(rates.size)
            derivatives.get_mutable_vector().SetFromVector(rates + 0.0 * u)

        def _calc_control(self, context, output):
            valid, *_, u = self._terms(context)
            output.SetFromVector(np.array([u]) if valid else np.zeros(1))

        def _calc_status(self, context, output):
            valid, *_, u_unsat, u = self._terms(context)
            code = _status(u_unsat, u) if valid else float(ControllerStatus.INVALID_INPUT)
            output.SetFromVector(np.array([code]))

    return Impl


Pid = Pid_[None]


@TemplateSystem.define("DiscretePid_", T_list=(float, AutoDiffXd))
def DiscretePid_(T):
    class Impl(LeafSystem_[T]):
        r"""Sampled PID with gains in continuous-time units (period-aware).

        .. pydrake_system::

            name: DiscretePid
            input_ports:
            - reference
            - measurement
            output_ports:
            - control
            - status

        At each sample k (period ``T`` [s]), with backward-Euler integration:

        .. math::

            I_k = I_{k-1} + T e_k,\qquad
            D_k = \alpha D_{k-1} + (1-\alpha)\frac{d_k - d_{k-1}}{T},\quad
            \alpha = \frac{T_f}{T_f + T}

        The per-sample gains of a textbook loop are ``Ki·T`` and ``Kd/T``.
        ``control`` is computed from the current input and the stored state
        (direct feedthrough, no extra sample of delay); put a
        ``ZeroOrderHold`` on a continuous measurement so the output is held
        between samples. No derivative kick on the first sample. State:
        ``I`` (ki ≠ 0) and ``(D, d_prev, started)`` (kd ≠ 0).
        """

        def _construct(self, config=PidConfig(), period=1.0 / 64.0, converter=None):
            LeafSystem_[T].__init__(self, converter)
            if not isinstance(config, PidConfig):
                raise TypeError(f"config must be a PidConfig; found {type(config).__name__}")
            self.config = config
            self.period = check_positive("period", period)
            self._layout = _layout(config, 3)
            _declare_pid_ports(self)
            if self._layout:
                self._state = self.DeclareDiscreteState(_num_states(self._layout))
                self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
            self.DeclareVectorOutputPort("control", 1, self._calc_control)
            self.DeclareVectorOutputPort("status", 1, self._calc_status)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.config, other.period, converter=converter)

        def operating_state(self, inputs, control=None) -> np.ndarray:
            """The running state at an operating point (for linearisation).

            ``inputs``: {"reference": r, "measurement": y}; ``control``: the
            output u held there. The integral gives u (0 without ``control``);
            the derivative part is settled and *started* ``(D, d_prev, started)
            = (0, d, 1)``: the default context's "not started" state zeroes the
            derivative of the first sample, which would drop it from the
            linearisation.
            """
            return _operating_state(self, inputs, control, lambda signal: [0.0, signal, 1.0])

        def _step(self, context):
            """The next state and the output for the current sample."""
            r, y, valid = _read(self, context)
            cfg, dt, layout = self.config, self.period, self._layout
            x = context.get_discrete_state(self._state).CopyToVector() if layout else []
            error = r - y
            nxt = np.zeros(_num_states(layout), dtype=object)
            derivative = 0.0
            if "derivative" in layout:
                filtered, previous, started = x[layout["derivative"]]
                signal = -y if cfg.derivative_on == "measurement" else error
                raw = (signal - previous) / dt if started > 0.5 else 0.0 * signal
                alpha = cfg.derivative_filter / (cfg.derivative_filter + dt)
                derivative = alpha * filtered + (1.0 - alpha) * raw
                nxt[layout["derivative"]] = [derivative, signal, 1.0 + 0.0 * signal]
            integral = 0.0
            if "integral" in layout:
                limit = cfg.integral_limit
                previous_integral = x[layout["integral"]][0]
                integral = clip(previous_integral + dt * error, -limit, limit)
            u_unsat, u = pid_terms(cfg, error, integral, derivative)
            if "integral" in layout and cfg.anti_windup != "none":
                rate = integral_rate(cfg, error, u_unsat, u)
                integral = clip(previous_integral + dt * rate, -limit, limit)
                u_unsat, u = pid_terms(cfg, error, integral, derivative)
            if "integral" in layout:
                nxt[layout["integral"]] = integral
            return valid, nxt, u_unsat, u

        def _update(self, context, discrete_state):
            valid, nxt, *_ = self._step(context)
            if valid:
                discrete_state.get_mutable_vector(self._state).SetFromVector(nxt)

        def _calc_control(self, context, output):
            valid, _, _, u = self._step(context)
            output.SetFromVector(np.array([u]) if valid else np.zeros(1))

        def _calc_status(self, context, output):
            valid, _, u_unsat, u = self._step(context)
            code = _status(u_unsat, u) if valid else float(ControllerStatus.INVALID_INPUT)
            output.SetFromVector(np.array([code]))

    return Impl


DiscretePid = DiscretePid_[None]
