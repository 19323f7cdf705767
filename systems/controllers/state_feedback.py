"""State feedback u = −K (x − x_ref) + u_ref, and its servo form with integral action."""

from __future__ import annotations

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from modelfirst.systems.controllers.pid import ControllerStatus
from modelfirst.systems.numerics import clip, is_float_array
from modelfirst.systems.validation import as_matrix, check_positive, check_vector


def _gain(K):
    K = as_matrix("K", K, (None, None))
    return K


@TemplateSystem.define("StateFeedback_", T_list=(float, AutoDiffXd))
def StateFeedback_(T):
    class Impl(LeafSystem_[T]):
        r"""Static state feedback with an operating point and optional saturation.

        .. pydrake_system::

            name: StateFeedback
            input_ports:
            - state
            output_ports:
            - control
            - status

        .. math:: u = \mathrm{sat}_{u_{max}}\big(u_{ref} - K(x - x_{ref})\big)

        ``K`` (m×n) from ``modelfirst.analysis.design`` (``lqr``, ``place``...);
        ``x_ref`` (n) and ``u_ref`` (m) default to zero; ``u_max`` is a
        symmetric bound (inf: none). Angles that wrap (``wrap``: indices of
        state entries) are compared modulo 2π, so an upright pendulum at
        θ = −π is the same target as θ = π. A non-finite state gives
        ``u = u_ref`` clipped and ``status = INVALID_INPUT``.
        """

        def _construct(self, K, *, x_ref=None, u_ref=None, u_max=np.inf, wrap=(), converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.K = _gain(K)
            m, n = self.K.shape
            self.x_ref = np.zeros(n) if x_ref is None else check_vector("x_ref", x_ref, n)
            self.u_ref = np.zeros(m) if u_ref is None else check_vector("u_ref", u_ref, m)
            self.u_max = check_positive("u_max", u_max, allow_inf=True)
            self.wrap = tuple(int(i) for i in wrap)
            if any(not 0 <= i < n for i in self.wrap):
                raise ValueError(f"wrap indices must be in [0, {n}); found {self.wrap}")
            self._x = self.DeclareVectorInputPort("state", n)
            self.DeclareVectorOutputPort("control", m, self._calc_control)
            self.DeclareVectorOutputPort("status", 1, self._calc_status)

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other.K,
                x_ref=other.x_ref,
                u_ref=other.u_ref,
                u_max=other.u_max,
                wrap=other.wrap,
                converter=converter,
            )

        def _law(self, context):
            x = self._x.Eval(context)
            valid = not is_float_array(x) or bool(np.all(np.isfinite(x)))
            dx = x - self.x_ref if valid else np.zeros_like(self.x_ref)
            for i in self.wrap:
                if is_float_array(dx):
                    dx[i] = np.angle(np.exp(1j * dx[i]))
            u_unsat = self.u_ref - self.K @ dx
            return valid, u_unsat, clip(u_unsat, -self.u_max, self.u_max)

        def _calc_control(self, context, output):
            output.SetFromVector(self._law(context)[2])

        def _calc_status(self, context, output):
            valid, u_unsat, u = self._law(context)
            if not valid:
                code = ControllerStatus.INVALID_INPUT
            elif is_float_array(u) and np.any(u != u_unsat):
                code = ControllerStatus.SATURATED
            else:
                code = ControllerStatus.OK
            output.SetFromVector(np.array([float(code)]) + 0.0 * u[:1])

    return Impl


StateFeedback = StateFeedback_[None]


@TemplateSystem.define("ServoStateFeedback_", T_list=(float, AutoDiffXd))
def ServoStateFeedback_(T):
    class Impl(LeafSystem_[T]):
        r"""State feedback with integral action on ``y = C x``: zero static error.

        .. pydrake_system::

            name: ServoStateFeedback
            input_ports:
            - state
            - reference
            output_ports:
            - control

        .. math:: \dot z = r - Cx,\qquad u = \mathrm{sat}(-Kx - K_i z)

        ``(K, K_i)`` from ``modelfirst.analysis.design.servo_lqr``. The integrator is
        clamped while the output saturates (anti-windup). A non-finite
        input freezes the integrator and outputs zero.
        """

        def _construct(self, K, Ki, C, *, u_max=np.inf, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.K, self.Ki = _gain(K), _gain(Ki)
            m, n = self.K.shape
            self.C = as_matrix("C", C, (None, n))
            p = self.C.shape[0]
            if self.Ki.shape != (m, p):
                raise ValueError(
                    f"Incompatible dimensions of Ki; expected ({m}, {p}) but found {self.Ki.shape}"
                )
            self.u_max = check_positive("u_max", u_max, allow_inf=True)
            self._x = self.DeclareVectorInputPort("state", n)
            self._r = self.DeclareVectorInputPort("reference", p)
            self.DeclareContinuousState(p)
            self.DeclareVectorOutputPort("control", m, self._calc_control)

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self, other.K, other.Ki, other.C, u_max=other.u_max, converter=converter
            )

        def _law(self, context):
            x, r = self._x.Eval(context), self._r.Eval(context)
            z = context.get_continuous_state_vector().CopyToVector()
            valid = not is_float_array(x) or bool(np.all(np.isfinite(x)) and np.all(np.isfinite(r)))
            u_unsat = -self.K @ x - self.Ki @ z
            return valid, x, r, u_unsat, clip(u_unsat, -self.u_max, self.u_max)

        def DoCalcTimeDerivatives(self, context, derivatives):
            valid, x, r, u_unsat, u = self._law(context)
            rate = r - self.C @ x if valid else np.zeros(self.C.shape[0])
            if valid and is_float_array(u) and np.any(u != u_unsat):
                rate = 0.0 * rate
            derivatives.get_mutable_vector().SetFromVector(rate)

        def _calc_control(self, context, output):
            valid, *_, u = self._law(context)
            output.SetFromVector(u if valid else np.zeros(self.K.shape[0]))

    return Impl


ServoStateFeedback = ServoStateFeedback_[None]
