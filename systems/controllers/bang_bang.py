"""Minimum-time (bang-bang) control of the double integrator ẍ = u, |u| ≤ u_max."""

from __future__ import annotations

import enum

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from modelfirst.systems.numerics import is_float_array
from modelfirst.systems.validation import check_positive


class BangBangMode(enum.IntEnum):
    BANG = 0  # ±u_max on either side of the switching curve
    TERMINAL = 1  # near the origin: saturated linear law, no chattering


class BangBang(LeafSystem):
    r"""Time-optimal feedback for ẍ = u (course challenge ★★★, Pontryagin).

    .. pydrake_system::

        name: BangBang
        input_ports:
        - state
        output_ports:
        - control
        - mode

    Switching function :math:`s = x + \dot x|\dot x| / (2u_{max})` (the curve
    :math:`x = -\tfrac12\dot x|\dot x|` for u_max = 1): u = −u_max·sign(s), and
    on the curve u = −u_max·sign(ẋ) (one switch, time 2√(x₀/u_max) from rest).

    Near the origin the sign flips at every sample (chattering). Inside the
    terminal ball ‖(x, ẋ/ω)‖ ≤ ``terminal_radius`` (with ω = √(u_max / r)) the
    law becomes the critically damped, saturated :math:`u = -\omega^2 x - 2\omega\dot x`,
    which is continuous and converges without switching; the mode (an Enum in
    abstract state) is latched once entered. The control is sampled every
    ``period`` [s] and held (discrete state), like a real controller.
    A non-finite state gives u = 0.
    """

    def __init__(
        self, *, u_max: float = 1.0, terminal_radius: float = 1e-2, period: float = 1.0 / 1024.0
    ):
        super().__init__()
        self.u_max = check_positive("u_max", u_max)
        self.radius = check_positive("terminal_radius", terminal_radius)
        self.omega = np.sqrt(self.u_max / self.radius)
        self._x = self.DeclareVectorInputPort("state", 2)
        self._u = self.DeclareDiscreteState(1)
        self._mode = self.DeclareAbstractState(AbstractValue.Make(BangBangMode.BANG))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            check_positive("period", period), 0.0, self._update
        )
        self.DeclareStateOutputPort("control", self._u)
        self.DeclareVectorOutputPort(
            "mode",
            1,
            lambda c, out: out.SetFromVector([float(c.get_abstract_state(self._mode).get_value())]),
            prerequisites_of_calc={self.abstract_state_ticket(self._mode)},
        )

    def law(self, x: float, v: float, mode: BangBangMode) -> tuple[float, BangBangMode]:
        """(u, next mode) for a sampled state."""
        if mode == BangBangMode.BANG and np.hypot(x, v / self.omega) <= self.radius:
            mode = BangBangMode.TERMINAL
        if mode == BangBangMode.TERMINAL:
            u = -(self.omega**2) * x - 2.0 * self.omega * v
            return float(np.clip(u, -self.u_max, self.u_max)), mode
        s = x + v * abs(v) / (2.0 * self.u_max)
        direction = np.sign(s) if s != 0.0 else np.sign(v)
        return float(-self.u_max * direction), mode

    def _update(self, context, state):
        x = self._x.Eval(context)
        mode = context.get_abstract_state(self._mode).get_value()
        if not (is_float_array(x) and np.all(np.isfinite(x))):
            u = 0.0
        else:
            u, mode = self.law(float(x[0]), float(x[1]), mode)
        state.get_mutable_discrete_state(self._u).SetFromVector([u])
        state.get_mutable_abstract_state(self._mode).set_value(mode)
