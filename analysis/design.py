"""State-space design: pole placement, observers, LQR (continuous, discrete, finite
horizon, servo), Ziegler–Nichols and a PID grid search."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal
from pydrake.systems.controllers import (
    FiniteHorizonLinearQuadraticRegulator,
    FiniteHorizonLinearQuadraticRegulatorOptions,
    LinearQuadraticRegulator,
)
from pydrake.systems.primitives import LinearSystem

from modelfirst.analysis.linear import (
    controllability_matrix,
    is_detectable,
    is_stabilizable,
    uncontrollable_modes,
    unobservable_modes,
)
from modelfirst.systems.validation import as_matrix, check_positive, state_space


def _check_controllable(A, B, what="placement"):
    """Staircase test (exact count, also for repeated or defective eigenvalues)."""
    modes = uncontrollable_modes(A, B)
    if modes:
        listed = ", ".join(f"{m:.4g}" for m in modes)
        raise ValueError(f"(A, B) is not controllable: modes {listed} cannot be moved by {what}")


def _poles(poles, n):
    poles = np.asarray(poles, complex).ravel()
    if poles.size != n:
        raise ValueError(f"expected {n} poles; found {poles.size}")
    for p in poles:
        if p.imag != 0 and not np.any(np.isclose(poles, np.conj(p))):
            raise ValueError(f"complex poles must come in conjugate pairs; {p} has no conjugate")
    return poles


def ackermann(A, B, poles) -> np.ndarray:
    r"""Single-input pole placement by Ackermann's formula.

    .. math:: K = e_n^\top\,\mathcal{C}^{-1}\,\varphi(A),\qquad
              \varphi(s) = \prod_i (s - p_i)

    so that the eigenvalues of ``A − B K`` are ``poles``. Returns K (1×n).
    """
    A, B, _, _ = state_space(A, B)
    n = A.shape[0]
    if B.shape[1] != 1:
        raise ValueError(f"Ackermann's formula is for a single input; found B of shape {B.shape}")
    poles = _poles(poles, n)
    _check_controllable(A, B)
    coeffs = np.real(np.poly(poles))
    phi = sum(c * np.linalg.matrix_power(A, n - i) for i, c in enumerate(coeffs))
    e_n = np.zeros((1, n))
    e_n[0, -1] = 1.0
    return e_n @ np.linalg.solve(controllability_matrix(A, B), phi)


def place(A, B, poles) -> np.ndarray:
    """Pole placement: Ackermann for one input, scipy's robust KNV0/YT method otherwise."""
    A, B, _, _ = state_space(A, B)
    if B.shape[1] == 1:
        return ackermann(A, B, poles)
    poles = _poles(poles, A.shape[0])
    _check_controllable(A, B)
    return scipy.signal.place_poles(A, B, poles, method="YT").gain_matrix


def observer_gain(A, C, poles) -> np.ndarray:
    r"""Luenberger gain L placing the eigenvalues of ``A − L C`` (duality: place(Aᵀ, Cᵀ)ᵀ)."""
    A, _, C, _ = state_space(A, C=C)
    try:
        return place(A.T, C.T, poles).T
    except ValueError as error:
        raise ValueError(
            str(error).replace("(A, B) is not controllable", "(A, C) is not observable")
        ) from None


def _check_weights(Q, R, n, m, q_name="Q"):
    Q = as_matrix(q_name, Q, (n, n))
    R = as_matrix("R", R, (m, m))
    if not np.allclose(Q, Q.T):
        raise ValueError(f"{q_name} must be symmetric")
    Q = 0.5 * (Q + Q.T)
    if np.linalg.eigvalsh(Q).min() < -1e-12 * max(1.0, np.abs(Q).max()):
        raise ValueError(f"{q_name} must be positive semidefinite")
    if not np.allclose(R, R.T) or np.linalg.eigvalsh(0.5 * (R + R.T)).min() <= 0:
        raise ValueError("R must be symmetric positive definite")
    return Q, 0.5 * (R + R.T)


def _listed(modes) -> str:
    return ", ".join(f"{m:.4g}" for m in modes)


def _check_riccati(A, B, Q, period):
    """The conditions for a stabilising Riccati solution, checked before any solver runs.

    (A, B) stabilisable, and no mode of A unobserved by Q on the stability
    boundary (imaginary axis, or unit circle with a period). Q only
    semidefinite (Q = cᵀc) is fine under these conditions.
    """
    if not is_stabilizable(A, B, period):
        where = "|z| ≥ 1" if period else "Re λ ≥ 0"
        raise ValueError(
            f"(A, B) is not stabilisable: among its uncontrollable modes "
            f"{_listed(uncontrollable_modes(A, B))} some are unstable ({where}); "
            "no feedback can move them"
        )
    tol = np.sqrt(np.finfo(float).eps) * max(1.0, np.linalg.norm(A))
    hidden = unobservable_modes(A, Q)
    boundary = [m for m in hidden if (abs(abs(m) - 1.0) if period else abs(m.real)) < tol]
    if boundary:
        where = "on the unit circle" if period else "on the imaginary axis"
        raise ValueError(
            f"Q does not penalise the modes {_listed(boundary)} {where}: the Riccati equation "
            "has no stabilising solution; weigh them in Q"
        )


def lqr(A, B, Q, R):
    r"""Continuous LQR: minimise :math:`\int x^\top Qx + u^\top Ru\,dt`.

    Returns (K, S) with u = −K x and :math:`A^\top S + SA - SBR^{-1}B^\top S + Q = 0`
    (the stabilising solution). Q may be semidefinite (Q = cᵀc). (A, B) must
    be stabilisable and Q must see every mode on the imaginary axis
    (``ValueError`` otherwise, before any solver runs). Drake's solver when
    (Q, A) is detectable (its requirement), scipy's otherwise.
    """
    A, B, _, _ = state_space(A, B)
    Q, R = _check_weights(Q, R, A.shape[0], B.shape[1])
    _check_riccati(A, B, Q, None)
    if is_detectable(A, Q):
        try:
            return LinearQuadraticRegulator(A, B, Q, R)
        except RuntimeError as error:  # numerically borderline after the checks above
            raise ValueError(f"the continuous Riccati equation failed: {error}") from None
    S = scipy.linalg.solve_continuous_are(A, B, Q, R)
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(R, B.T @ S)
    if not np.all(np.linalg.eigvals(A - B @ K).real < 0):
        raise ValueError("the continuous Riccati equation has no stabilising solution here")
    return K, S


def dlqr(A, B, Q, R):
    r"""Discrete LQR: minimise :math:`\sum x_k^\top Qx_k + u_k^\top Ru_k`; returns (K, S).

    u[k] = −K x[k], :math:`S = A^\top SA - A^\top SB(R + B^\top SB)^{-1}B^\top SA + Q`
    (the stabilising solution, scipy's generalised-eigenvalue solver), so Q
    may be semidefinite (Q = cᵀc). (A, B) must be stabilisable and Q must see
    every mode on the unit circle (``ValueError`` otherwise). Drake's DARE is
    not used: it aborts the process (SystemExit) when Q is semidefinite up
    to rounding.
    """
    A, B, _, _ = state_space(A, B)
    Q, R = _check_weights(Q, R, A.shape[0], B.shape[1])
    _check_riccati(A, B, Q, 1.0)
    try:
        S = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as error:
        raise ValueError(f"the discrete Riccati equation could not be solved: {error}") from None
    S = 0.5 * (S + S.T)
    K = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
    if not np.all(np.abs(np.linalg.eigvals(A - B @ K)) < 1.0):
        raise ValueError("the discrete Riccati equation has no stabilising solution here")
    return K, S


def finite_horizon_dlqr(A, B, Q, R, horizon: int, Qf=None):
    r"""Finite-horizon discrete LQR by the backward Riccati recursion (course, Theorem 4).

    .. math:: K_k = (R + B^\top P_{k+1}B)^{-1}B^\top P_{k+1}A,\quad
              P_k = Q + A^\top P_{k+1}(A - BK_k),\quad P_N = Q_f

    Returns (gains K_0..K_{N−1}, costs P_0..P_N); the optimal cost from x is xᵀP_k x.
    """
    A, B, _, _ = state_space(A, B)
    Q, R = _check_weights(Q, R, A.shape[0], B.shape[1])
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer; found {horizon!r}")
    P = [None] * (horizon + 1)
    K = [None] * horizon
    P[horizon] = Q if Qf is None else _check_weights(Qf, R, *B.shape, q_name="Qf")[0]
    for k in range(horizon - 1, -1, -1):
        Pn = P[k + 1]
        K[k] = np.linalg.solve(R + B.T @ Pn @ B, B.T @ Pn @ A)
        P[k] = Q + A.T @ Pn @ (A - B @ K[k])
    return K, P


def finite_horizon_lqr(A, B, Q, R, t_final: float, Qf=None):
    """Continuous finite-horizon LQR on [0, t_final] (Drake's); the result holds K(t) and S(t).

    ``t_final`` [s] must be finite and > 0, ``Qf`` symmetric positive semidefinite
    (checked here: Drake aborts the process on either).
    """
    A, B, _, _ = state_space(A, B)
    Q, R = _check_weights(Q, R, A.shape[0], B.shape[1])
    t_final = check_positive("t_final", t_final)
    n, m = B.shape
    system = LinearSystem(A, B, np.zeros((0, n)), np.zeros((0, m)))
    context = system.CreateDefaultContext()
    system.get_input_port().FixValue(context, np.zeros(m))
    options = FiniteHorizonLinearQuadraticRegulatorOptions()
    if Qf is not None:
        options.Qf = _check_weights(Qf, R, n, m, q_name="Qf")[0]
    return FiniteHorizonLinearQuadraticRegulator(system, context, 0.0, t_final, Q, R, options)


def servo_lqr(A, B, C, Q, R, Qi):
    r"""LQR with integral action on ``y = C x``: augment :math:`\dot z = r - Cx`.

    Returns (K, Ki) for :math:`u = -Kx - K_i z`; Qi weighs the integrator states.
    """
    A, B, C, _ = state_space(A, B, C)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    Aa = np.block([[A, np.zeros((n, p))], [-C, np.zeros((p, p))]])
    Ba = np.vstack([B, np.zeros((p, m))])
    Qa = np.block(
        [
            [as_matrix("Q", Q, (n, n)), np.zeros((n, p))],
            [np.zeros((p, n)), as_matrix("Qi", Qi, (p, p))],
        ]
    )
    Ka, _ = lqr(Aa, Ba, Qa, R)
    return Ka[:, :n], Ka[:, n:]


@dataclass(frozen=True)
class PidGains:
    kp: float
    ki: float
    kd: float


def ziegler_nichols(ultimate_gain: float, ultimate_period: float) -> PidGains:
    """Classic ZN PID: Kp = 0.6 K_u, Ki = 1.2 K_u / T_u, Kd = 0.075 K_u T_u (course formula)."""
    if not (ultimate_gain > 0 and ultimate_period > 0):
        raise ValueError(f"K_u and T_u must be > 0; found {ultimate_gain}, {ultimate_period}")
    ku, tu = ultimate_gain, ultimate_period
    return PidGains(0.6 * ku, 1.2 * ku / tu, 0.075 * ku * tu)


def oscillation(t, y) -> tuple[float, float]:
    """(growth ratio of successive peaks, mean period [s]) of an oscillating signal."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    y = y - y[len(y) // 2 :].mean()
    peaks = np.flatnonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:]) & (y[1:-1] > 0)) + 1
    if peaks.size < 3:
        return 0.0, np.nan
    heights = y[peaks]
    ratio = float(np.exp(np.mean(np.diff(np.log(np.maximum(heights, 1e-300))))))
    return ratio, float(np.mean(np.diff(t[peaks])))


def find_ultimate_gain(
    response: Callable[[float], tuple], k_low: float, k_high: float, *, iterations=30
):
    """K_u and T_u by simulation: bisection on a P gain between decaying and growing oscillation.

    ``response(kp) -> (t, y)`` simulates the closed loop under P control. At
    ``k_low`` the oscillation must decay, at ``k_high`` grow.
    """
    if oscillation(*response(k_low))[0] >= 1.0 or oscillation(*response(k_high))[0] <= 1.0:
        raise ValueError(f"the oscillation must decay at k_low={k_low} and grow at k_high={k_high}")
    for _ in range(iterations):
        mid = 0.5 * (k_low + k_high)
        ratio, _ = oscillation(*response(mid))
        k_low, k_high = (mid, k_high) if ratio < 1.0 else (k_low, mid)
    ku = 0.5 * (k_low + k_high)
    return ku, oscillation(*response(ku))[1]


def pid_grid_search(cost: Callable[[PidGains], float], kp: Iterable, ki: Iterable, kd: Iterable):
    """The gains minimising ``cost`` over the grid (course exercise 3); returns (gains, cost)."""
    best, best_cost = None, np.inf
    for p, i, d in itertools.product(kp, ki, kd):
        gains = PidGains(float(p), float(i), float(d))
        c = cost(gains)
        if c < best_cost:
            best, best_cost = gains, c
    if best is None:
        raise ValueError("the gain grid is empty")
    return best, float(best_cost)
