r"""Discrete Kalman filters: time-varying (linear) and extended (nonlinear plant).

Both share one LeafSystem, :class:`DiscreteKalmanFilter`, that runs the
predict / update cycle every period and outputs the innovation and its
normalised squared value (NIS) for monitoring: for a consistent filter,
:math:`\nu_k^\top S_k^{-1}\nu_k` is χ²-distributed with ``p`` degrees of freedom
(mean = measurement dimension). Steady-state filters come from Drake:
``SteadyStateKalmanFilter`` (continuous, a ``LuenbergerObserver``) and
``DiscreteTimeSteadyStateKalmanFilter`` (the gain, for
:class:`~modelfirst.systems.estimators.luenberger.DiscreteObserver`). Drake's
discrete Riccati solver aborts the process (``SystemExit``) when W is only
semidefinite up to rounding (W = G Gᵀ); the same predictor gain comes, by
duality, from ``modelfirst.analysis.design.dlqr``:
``L = dlqr(A.T, C.T, W, V)[0].T``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.numerics import rk4_step
from modelfirst.systems.plants.base import PlantModel
from modelfirst.systems.validation import as_matrix, check_positive, check_vector, state_space


def _covariance(name, value, n, *, definite=False):
    M = as_matrix(name, value, (n, n))
    if not np.allclose(M, M.T):
        raise ValueError(f"{name} must be symmetric positive semidefinite")
    smallest = np.linalg.eigvalsh(0.5 * (M + M.T)).min()
    if smallest < 0:
        raise ValueError(
            f"{name} must be symmetric positive semidefinite; found eigenvalue {smallest:.3g}"
        )
    if definite and smallest <= 1e-14 * max(1.0, np.abs(M).max()):
        raise ValueError(
            f"{name} must be symmetric positive definite (the innovation covariance "
            f"H P Hᵀ + {name} is inverted at every sample); found eigenvalue {smallest:.3g}"
        )
    return 0.5 * (M + M.T)


class DiscreteKalmanFilter(LeafSystem):
    r"""Kalman filter on a (possibly linearised) discrete model.

    .. pydrake_system::

        name: DiscreteKalmanFilter
        input_ports:
        - control
        - measurement
        output_ports:
        - estimated_state
        - covariance
        - innovation
        - nis

    Each sample k (period ``T``) predicts with the input applied over the last
    period, then corrects with :math:`y_k` ("current estimator": the output is
    :math:`\hat x_{k|k}`, so a feedback law reading it at :math:`t_k` acts on
    the freshest estimate, and the input the filter predicts with is the one
    the plant really received):

    .. math::

        \hat x^- = f(\hat x_{k-1}, u_{k-1}),\quad P^- = F P_{k-1} F^\top + W

        \nu = y_k - h(\hat x^-),\ S = H P^- H^\top + V,\ K = P^-H^\top S^{-1},\
        \hat x_k = \hat x^- + K\nu,\ P_k = (I-KH)P^-(I-KH)^\top + KVK^\top

    At k = 0 the prior is ``(x0, P0)``. ``transition(x, u) -> (x_next, F)`` and
    ``measure(x) -> (y, H)`` give the model and its Jacobians. Outputs: x̂
    [state units], P (flattened n²), the innovation ν and the NIS
    :math:`\nu^\top S^{-1}\nu`. A non-finite measurement skips the
    correction (prediction only) and reports NIS = NaN. W and P0 must be
    symmetric positive semidefinite, V positive definite (so that S is
    invertible at every sample, whatever P has become).
    """

    def __init__(
        self, *, transition: Callable, measure: Callable, W, V, period, x0, P0, num_inputs
    ):
        super().__init__()
        x0 = check_vector("x0", x0)
        n = x0.size
        self._W = _covariance("W", W, n)
        self._P0 = _covariance("P0", P0, n)
        y0, _ = measure(x0)
        p = len(y0)
        self._V = _covariance("V", V, p, definite=True)
        self._transition, self._measure = transition, measure
        self._n, self._p = n, p
        self._u = self.DeclareVectorInputPort("control", num_inputs)
        self._y = self.DeclareVectorInputPort("measurement", p)
        # State: x̂ (n), P (n²), ν (p), NIS (1), started (1).
        initial = np.concatenate([x0, self._P0.ravel(), np.zeros(p), [np.nan, 0.0]])
        self._state = self.DeclareDiscreteState(BasicVector(initial))
        self.DeclarePeriodicDiscreteUpdateEvent(check_positive("period", period), 0.0, self._update)
        n2 = n * n
        parts = {
            "estimated_state": slice(0, n),
            "covariance": slice(n, n + n2),
            "innovation": slice(n + n2, n + n2 + p),
            "nis": slice(n + n2 + p, n + n2 + p + 1),
        }
        for name, part in parts.items():
            self.DeclareVectorOutputPort(
                name,
                part.stop - part.start,
                lambda context, out, part=part: out.SetFromVector(
                    context.get_discrete_state(self._state).CopyToVector()[part]
                ),
                prerequisites_of_calc={self.xd_ticket()},
            )

    def _update(self, context, discrete_state):
        n, p = self._n, self._p
        s = context.get_discrete_state(self._state).CopyToVector()
        x, P, started = s[:n], s[n : n + n * n].reshape(n, n), s[-1]
        if started:
            x, F = self._transition(x, self._u.Eval(context))
            P = F @ P @ F.T + self._W
        y = self._y.Eval(context)
        nu, nis = np.zeros(p), np.nan
        if np.all(np.isfinite(y)):
            y_hat, H = self._measure(x)
            nu = y - y_hat
            S = H @ P @ H.T + self._V
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ nu
            I_KH = np.eye(n) - K @ H
            P = I_KH @ P @ I_KH.T + K @ self._V @ K.T
            nis = float(nu @ np.linalg.solve(S, nu))
        P = 0.5 * (P + P.T)
        out = np.concatenate([x, P.ravel(), nu, [nis, 1.0]])
        discrete_state.get_mutable_vector(self._state).SetFromVector(out)


def TimeVaryingKalmanFilter(A, B, C, W, V, *, period, x0, P0) -> DiscreteKalmanFilter:
    """Linear discrete Kalman filter for x[k+1] = A x + B u + w, y = C x + v."""
    A, B, C, _ = state_space(A, B, C)
    return DiscreteKalmanFilter(
        transition=lambda x, u: (A @ x + B @ u, A),
        measure=lambda x: (C @ x, C),
        W=W,
        V=V,
        period=period,
        x0=x0,
        P0=P0,
        num_inputs=B.shape[1],
    )


def _jacobian(fn, x):
    """(fn(x), ∂fn/∂x) by forward AutoDiffXd through the same code."""
    ad = InitializeAutoDiff(np.asarray(x, float))[:, 0]
    with np.errstate(all="ignore"):
        out = np.asarray(fn(np.array(ad, dtype=object)), dtype=object).reshape(-1, 1)
    return ExtractValue(out)[:, 0], ExtractGradient(out)


def ExtendedKalmanFilter(
    model: PlantModel, *, C=None, measure=None, W, V, period, x0, P0, substeps=4
) -> DiscreteKalmanFilter:
    r"""EKF for a continuous plant model under a zero-order-hold input.

    The transition is ``substeps`` RK4 steps of ``model.dynamics`` over one
    period; its Jacobian F and the measurement Jacobian H come from
    ``AutoDiffXd`` through the plant's own dynamics (no hand-written
    derivatives). Measure either linearly (``C``) or with ``measure(x)``
    written generically over the scalar type.
    """
    if not isinstance(model, PlantModel) or model.period is not None:
        raise TypeError("ExtendedKalmanFilter needs a continuous-time PlantModel")
    dt = check_positive("period", period)
    if (C is None) == (measure is None):
        raise ValueError("give exactly one of C (linear measurement) or measure(x)")
    h = (lambda x: as_matrix("C", C, (None, model.num_states)) @ x) if C is not None else measure

    def transition(x, u):
        return _jacobian(lambda z: rk4_step(model, z, u, dt, substeps), x)

    return DiscreteKalmanFilter(
        transition=transition,
        measure=lambda x: _jacobian(h, x),
        W=W,
        V=V,
        period=dt,
        x0=x0,
        P0=P0,
        num_inputs=model.num_inputs,
    )
