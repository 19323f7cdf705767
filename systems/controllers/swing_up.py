r"""Energy-pumping swing-up with an LQR catch at the top (a hybrid controller).

Pendulum (torque u, θ = 0 hanging): :math:`\dot E = u\dot\theta - b\dot\theta^2`,
so :math:`u = \mathrm{sat}\big(k\,(E_{top} - E)\,\dot\theta\big)` drives E to the
upright energy :math:`E_{top} = 2mgl` (zero at the bottom).

Cart-pole (force on the cart): with the cart acceleration a, the pole's
energy :math:`E = \tfrac12 m_p l^2\dot\theta^2 - m_p g l\cos\theta` obeys
:math:`\dot E = -m_p l\,a\,\dot\theta\cos\theta`; the course's law
:math:`a = k\,(E - E_{top})\,\dot\theta\cos\theta` (plus a PD on the cart
position) pumps E to :math:`E_{top} = m_p g l`, and the force that produces
``a`` comes from partial feedback linearisation of the cart.

Near the top (:math:`|\theta - \pi| <` ``catch_angle``, default 0.3 rad) an LQR
takes over; it hands back only beyond ``release_angle`` (hysteresis, default
0.6 rad), so the mode does not chatter. The mode is an Enum in abstract
state, updated by a periodic unrestricted event, and exposed on ``mode``.
"""

from __future__ import annotations

import enum

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from modelfirst.systems.numerics import is_float_array
from modelfirst.systems.plants import CartPole, Pendulum
from modelfirst.systems.validation import as_matrix, check_positive


class SwingUpMode(enum.IntEnum):
    SWING = 0
    BALANCE = 1


class EnergySwingUp(LeafSystem):
    """Swing-up + LQR for a :class:`Pendulum` or a :class:`CartPole`.

    .. pydrake_system::

        name: EnergySwingUp
        input_ports:
        - state
        output_ports:
        - control
        - mode

    Parameters
    ----------
    model : Pendulum or CartPole
    K : array (1, n)
        LQR gain at the upright equilibrium (``modelfirst.analysis.design.lqr`` on
        ``linearize(Plant(model), *model.upright())``).
    u_max : float
        Actuator limit [N·m or N]; both laws are saturated.
    gain : float
        Energy gain k.
    cart_gains : (float, float)
        PD on the cart position during the swing (cart-pole only) [1/s², 1/s].
    period : float
        Mode-update period [s].
    """

    def __init__(
        self,
        model,
        K,
        *,
        u_max: float,
        gain: float = 1.0,
        catch_angle: float = 0.3,
        release_angle: float = 0.6,
        cart_gains=(1.0, 2.0),
        period: float = 1.0 / 256.0,
    ):
        super().__init__()
        if not isinstance(model, Pendulum | CartPole):
            raise TypeError(f"model must be a Pendulum or a CartPole; found {type(model).__name__}")
        self.model = model
        self.K = as_matrix("K", K, (1, model.num_states))
        self.u_max = check_positive("u_max", u_max)
        self.gain = check_positive("gain", gain)
        self.catch_angle = check_positive("catch_angle", catch_angle)
        self.release_angle = check_positive("release_angle", release_angle)
        if self.release_angle <= self.catch_angle:
            raise ValueError(
                f"release_angle must exceed catch_angle; found {release_angle} <= {catch_angle}"
            )
        self.cart_gains = tuple(float(g) for g in cart_gains)
        self._theta = 0 if isinstance(model, Pendulum) else 1
        self._x = self.DeclareVectorInputPort("state", model.num_states)
        self._mode = self.DeclareAbstractState(AbstractValue.Make(SwingUpMode.SWING))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            check_positive("period", period), 0.0, self._update
        )
        self.DeclareVectorOutputPort("control", 1, self._calc_control)
        self.DeclareVectorOutputPort(
            "mode",
            1,
            lambda c, out: out.SetFromVector([float(c.get_abstract_state(self._mode).get_value())]),
            prerequisites_of_calc={self.abstract_state_ticket(self._mode)},
        )

    def angle_from_top(self, x) -> float:
        return float(np.angle(np.exp(1j * (x[self._theta] - np.pi))))

    def swing(self, x) -> float:
        """The energy-pumping law (saturated)."""
        m = self.model
        if isinstance(m, Pendulum):
            e_top = 2.0 * m.mass * m.gravity * m.length
            u = self.gain * (e_top - m.energy(x)) * x[1]
        else:
            pos, theta, v, omega = x
            mp, mc, l, g = m.pole_mass, m.cart_mass, m.length, m.gravity
            energy = 0.5 * mp * l**2 * omega**2 - mp * g * l * np.cos(theta)
            kp, kd = self.cart_gains
            a = self.gain * (energy - mp * g * l) * omega * np.cos(theta) - kp * pos - kd * v
            s, c = np.sin(theta), np.cos(theta)
            u = a * (mc + mp * s**2) - mp * s * (l * omega**2 + g * c)  # cart PFL
        return float(np.clip(u, -self.u_max, self.u_max))

    def balance(self, x) -> float:
        dx = np.array(x, float) - self.model.upright().x
        dx[self._theta] = self.angle_from_top(x)
        return float(np.clip(-(self.K @ dx)[0], -self.u_max, self.u_max))

    def _calc_control(self, context, output):
        x = self._x.Eval(context)
        if not (is_float_array(x) and np.all(np.isfinite(x))):
            output.SetFromVector([0.0])
            return
        mode = context.get_abstract_state(self._mode).get_value()
        output.SetFromVector([self.balance(x) if mode == SwingUpMode.BALANCE else self.swing(x)])

    def _update(self, context, state):
        x = self._x.Eval(context)
        if not np.all(np.isfinite(x)):
            return
        mode = context.get_abstract_state(self._mode).get_value()
        error = abs(self.angle_from_top(x))
        if mode == SwingUpMode.SWING and error < self.catch_angle:
            mode = SwingUpMode.BALANCE
        elif mode == SwingUpMode.BALANCE and error > self.release_angle:
            mode = SwingUpMode.SWING
        state.get_mutable_abstract_state(self._mode).set_value(mode)
