"""Discrete Luenberger observer (predictor form); Drake's LuenbergerObserver covers
continuous time."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.numerics import is_float_array
from modelfirst.systems.validation import as_matrix, check_positive, check_vector, state_space


class DiscreteObserver(LeafSystem):
    r"""Predictor-form observer for :math:`x_{k+1} = A x_k + B u_k,\ y_k = C x_k`.

    .. pydrake_system::

        name: DiscreteObserver
        input_ports:
        - control
        - measurement
        output_ports:
        - estimated_state

    .. math:: \hat x_{k+1} = A\hat x_k + B u_k + L\,(y_k - C\hat x_k)

    The estimation error obeys :math:`e_{k+1} = (A - LC)e_k`: choose L with
    ``modelfirst.analysis.design.observer_gain`` (Luenberger) or from a steady-state
    Kalman design by duality, ``dlqr(A.T, C.T, W, V)[0].T`` (scipy's Riccati solver:
    a semidefinite W is fine, where Drake's ``DiscreteTimeSteadyStateKalmanFilter``
    aborts the process). ``period`` [s]
    is the sample time. A non-finite measurement skips the correction
    (open-loop prediction) for that sample.
    """

    def __init__(self, A, B, C, L, *, period: float, x0=None):
        super().__init__()
        A, B, C, _ = state_space(A, B, C)
        n, m, p = A.shape[0], B.shape[1], C.shape[0]
        self.A, self.B, self.C = A, B, C
        self.L = as_matrix("L", L, (n, p))
        x0 = np.zeros(n) if x0 is None else check_vector("x0", x0, n)
        self._u = self.DeclareVectorInputPort("control", m)
        self._y = self.DeclareVectorInputPort("measurement", p)
        self._xhat = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(check_positive("period", period), 0.0, self._update)
        self.DeclareStateOutputPort("estimated_state", self._xhat)

    def _update(self, context, discrete_state):
        xhat = context.get_discrete_state(self._xhat).CopyToVector()
        u, y = self._u.Eval(context), self._y.Eval(context)
        nxt = self.A @ xhat + self.B @ u
        if not is_float_array(y) or np.all(np.isfinite(y)):
            nxt = nxt + self.L @ (y - self.C @ xhat)
        discrete_state.get_mutable_vector(self._xhat).SetFromVector(nxt)
