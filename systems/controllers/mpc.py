r"""Constrained linear MPC as a Drake block, exact on every feasible step.

The model is linear about an operating point, :math:`x_{k+1} - x_{op} = A (x_k - x_{op})
+ B (u_k - u_{op})`; every limit, reference and input is absolute. Over the inputs
:math:`U = (u_0, …, u_{N-1})` the QP is

.. math::

    \min_{U, s \ge 0}\ \sum_{k=1}^{N} (x_k - r_k)^\top Q_k (x_k - r_k)
        + \sum_{k=0}^{N-1} (u_k - u_r)^\top R (u_k - u_r) + \rho\,\mathbf 1^\top s
        + \tfrac{\epsilon}{2} s^\top s

    u_{min} \le u_k \le u_{max},\quad |u_k - u_{k-1}| \le \Delta u_{max},\quad
    x_{min} - s \le x_k \le x_{max} + s,\quad F x_{k+1} + G u_k \le h

with :math:`Q_N = P` from the discrete Riccati equation (so that, without active
constraints, the first input is exactly the LQR law :math:`u = u_{op} - K (x - x_{op})`).
State bounds are soft with an exact L1 penalty: a state bound never makes the problem
infeasible, and the slack is zero whenever the hard problem is feasible and ρ exceeds the
largest multiplier (:math:`\epsilon = 10^{-6}\rho` only keeps the QP strictly convex).

Forms (the same optimum, different variables):

- ``"prestabilised"``: :math:`u_k = -K \delta x_k + v_k` with the LQR gain, variables
  :math:`v`. With the Riccati terminal cost the Hessian is exactly
  :math:`I_N \otimes 2(R + B^\top P B)` — condition number that of
  :math:`R + B^\top P B` for every horizon, even for an unstable plant.
- ``"condensed"``: the course's :math:`X = \Phi x_0 + \Gamma U` (inputs as variables; its
  Hessian's conditioning grows with the horizon for an unstable plant).
- ``"sparse"``: inputs and states as variables, the dynamics as equality rows.

Solvers: ``"daqp"`` (dual active set, dense; the default, on the prestabilised form:
exact to round-off), ``"proxsuite"`` (proximal augmented Lagrangian, sparse), ``"osqp"``
(operator splitting, polished), ``"admm"`` (ours, OSQP's splitting with a cached Cholesky
factor) and ``"fista"`` (accelerated projected gradient on the condensed form; input boxes
only). ``solve_exact`` (Clarabel, tolerances 1e-10) is the reference.

Every solve is a function of its data and of the warm start passed in: a solver keeps
only factorisations of the fixed matrices (and resets its step size before each solve),
so two simulations of the same diagram give bitwise-identical inputs, whatever ran
between them. No wall-clock limit applies unless ``time_limit`` is set.
"""

from __future__ import annotations

import atexit
import enum
import time
import weakref
from dataclasses import dataclass
from typing import ClassVar

import daqp
import numpy as np
import osqp
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.validation import (
    as_matrix,
    check_choice,
    check_positive,
    check_vector,
    state_space,
)

SOLVERS = ("daqp", "proxsuite", "osqp", "admm", "fista")
FORMS = ("prestabilised", "condensed", "sparse")
DEFAULT_FORM = {
    "daqp": "prestabilised",
    "proxsuite": "sparse",
    "osqp": "sparse",
    "admm": "condensed",
    "fista": "condensed",
}
_BIG = 1e20  # what "no bound" is for the solvers that take no infinities
ITERATIVE_MAX_ITER = 4000  # default cap of proxsuite, osqp, admm and fista


class MpcStatus(enum.IntEnum):
    SOLVED = 0
    INACCURATE = 1  # stopped early (iteration or time cap) or loose tolerance: projected input
    FALLBACK = 2  # no usable solution: shifted previous plan, else LQR, within the limits
    INFEASIBLE = 3  # the hard constraints (inputs, rates) cannot be met: fallback applied


def _vector(name, value, size, fill):
    if value is None:
        return np.full(size, fill)
    v = np.atleast_1d(np.asarray(value, float))
    if v.ndim != 1 or v.size not in (1, size):
        raise ValueError(f"{name} must have 1 or {size} values; found shape {v.shape}")
    if np.any(np.isnan(v)):
        raise ValueError(f"{name} must not be NaN")
    return np.broadcast_to(v, (size,)).copy()


@dataclass(frozen=True, eq=False)
class MpcConfig:
    """Horizon, weights, limits and solver of a linear MPC (SI units of the model).

    Boxes ``u_min ≤ u ≤ u_max``, rates ``|Δu| ≤ du_max`` (hard), state boxes
    ``x_min ≤ x ≤ x_max`` (soft, weight ``slack_weight`` per unit of violation),
    and general hard constraints ``F x_{k+1} + G u_k ≤ h`` for every step — all on the
    absolute state and input, whatever the operating point. ``form`` defaults to the
    solver's own (:data:`DEFAULT_FORM`). ``max_iter`` caps the iterations of every
    solver (``None``: 4000 for the iterative ones; for daqp, whose iterations add or
    drop one constraint each, 4 per constraint row, so that only a cycling solve is
    capped); ``time_limit`` [s] (``None``: none) is for real-time sessions only, since
    a result that depends on the clock is not reproducible. ``tolerance`` is the
    iterative solvers' stopping tolerance (daqp and the reference are exact).
    """

    horizon: int = 30
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    u_min: object = None
    u_max: object = None
    du_max: object = None
    x_min: object = None
    x_max: object = None
    F: np.ndarray | None = None
    G: np.ndarray | None = None
    h: object = None
    slack_weight: float = 1e4
    solver: str = "daqp"
    form: str | None = None
    max_iter: int | None = None
    time_limit: float | None = None
    tolerance: float = 1e-7

    def __post_init__(self):
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer; found {self.horizon!r}")
        check_choice("solver", self.solver, SOLVERS)
        if self.form is not None:
            check_choice("form", self.form, FORMS)
        if self.solver == "fista" and self.resolved_form != "condensed":
            raise ValueError("the fista solver needs the condensed form")
        check_positive("slack_weight", self.slack_weight)
        if self.time_limit is not None:
            check_positive("time_limit", self.time_limit)
        check_positive("tolerance", self.tolerance)
        if self.max_iter is not None:
            if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int):
                raise ValueError(f"max_iter must be a positive integer; found {self.max_iter!r}")
            check_positive("max_iter", self.max_iter)
        if (self.F is not None or self.G is not None) != (self.h is not None):
            raise ValueError("general constraints need F or G and h (F x + G u ≤ h)")

    @property
    def resolved_form(self) -> str:
        return self.form or DEFAULT_FORM[self.solver]


@dataclass(frozen=True, eq=False)
class MpcSolution:
    """One solve: ``status`` is ``"solved"``, ``"inaccurate"`` (stopped early or loose
    tolerance; ``inputs`` is the last iterate), ``"infeasible"`` or ``"failed"`` (no
    usable iterate: ``inputs`` is ``None``). ``inputs`` (N×m) are absolute; ``warm`` is
    the start for the next step (the solution shifted by one step)."""

    status: str
    inputs: np.ndarray | None
    slacks: np.ndarray | None
    iterations: int
    seconds: float
    warm: tuple | None


def _riccati(A, B, Q, R):
    """(P, K) of the discrete LQR, with errors that name the problem."""
    closed = None
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        closed = np.abs(np.linalg.eigvals(A - B @ K)).max()
    except (np.linalg.LinAlgError, ValueError):
        pass
    if closed is None or not np.isfinite(closed) or closed >= 1.0:
        raise ValueError(
            "the Riccati equation of (A, B, Q, R) has no stabilising solution: (A, B) must be "
            "stabilisable and (Q, A) must have no unobservable mode on the unit circle"
        )
    return P, K


class MpcQp:
    """The MPC QP of a discrete model (A, B) about ``(x_op, u_op)``: built once, solved for
    many (x0, r, u_ref, u_prev), all absolute. ``config.form`` picks the variables (module
    docstring); all forms give the same optimum.

    The QP is ``min ½ zᵀPz + qᵀz  s.t.  l ≤ A_qp z ≤ u``; the inputs are
    ``U = Uz z + Uc δx0 + u_op`` and the predicted states ``X = Xz z + Xc δx0 + x_op``.
    """

    def __init__(self, A, B, config: MpcConfig, *, x_op=None, u_op=None):
        A, B, _, _ = state_space(A, B)
        self.A, self.B, self.config = A, B, config
        self.form = config.resolved_form
        n, m, N = A.shape[0], B.shape[1], config.horizon
        self.n, self.m, self.N = n, m, N
        self.x_op = _vector("x_op", x_op, n, 0.0)
        self.u_op = _vector("u_op", u_op, m, 0.0)
        if not np.all(np.isfinite(self.x_op)) or not np.all(np.isfinite(self.u_op)):
            raise ValueError("x_op and u_op must be finite")
        Q = np.eye(n) if config.Q is None else as_matrix("Q", config.Q, (n, n))
        R = np.eye(m) if config.R is None else as_matrix("R", config.R, (m, m))
        if not np.allclose(Q, Q.T) or np.linalg.eigvalsh(0.5 * (Q + Q.T)).min() < -1e-12 * max(
            1.0, np.abs(Q).max()
        ):
            raise ValueError("Q must be symmetric positive semidefinite")
        if not np.allclose(R, R.T) or np.linalg.eigvalsh(0.5 * (R + R.T)).min() <= 0:
            raise ValueError("R must be symmetric positive definite")
        P_dare, self.K = _riccati(A, B, Q, R)  # LQR: u = u_op − K (x − x_op)
        self.u_min = _vector("u_min", config.u_min, m, -np.inf)
        self.u_max = _vector("u_max", config.u_max, m, np.inf)
        self.du_max = _vector("du_max", config.du_max, m, np.inf)
        self.x_min = _vector("x_min", config.x_min, n, -np.inf)
        self.x_max = _vector("x_max", config.x_max, n, np.inf)
        if np.any(self.u_min > self.u_max) or np.any(self.x_min > self.x_max):
            raise ValueError("lower bounds must not exceed upper bounds")
        for name in ("u_min", "x_min"):
            if np.any(getattr(self, name) == np.inf):
                raise ValueError(f"{name} must not be +inf (no bound is -inf or None)")
        for name in ("u_max", "x_max"):
            if np.any(getattr(self, name) == -np.inf):
                raise ValueError(f"{name} must not be -inf (no bound is +inf or None)")
        if np.any(self.du_max <= 0):
            raise ValueError(f"du_max must be > 0; found {self.du_max}")
        self.soft = np.flatnonzero(np.isfinite(self.x_min) | np.isfinite(self.x_max))
        nu, nx, ns = N * m, N * n, N * self.soft.size
        self.num_slack = ns
        self._maps(A, B, P_dare)
        self.Qbar = scipy.linalg.block_diag(*([Q] * (N - 1) + [P_dare]))
        self.Rbar = scipy.linalg.block_diag(*([R] * N))
        self.P = 2 * (self.Xz.T @ self.Qbar @ self.Xz + self.Uz.T @ self.Rbar @ self.Uz)
        self.P += 1e-6 * config.slack_weight * self.Sz.T @ self.Sz
        self.P = 0.5 * (self.P + self.P.T)
        self.Csel = np.zeros((ns, nx))
        for k in range(N):
            for a, i in enumerate(self.soft):
                self.Csel[k * self.soft.size + a, k * n + i] = 1.0
        self.D = np.eye(nu) - np.eye(nu, k=-m)  # Δu_k = u_k − u_{k−1}
        rows = [self.Uz]
        self.has_rate = bool(np.any(np.isfinite(self.du_max)))
        if self.has_rate:
            rows.append(self.D @ self.Uz)
        if ns:
            CX = self.Csel @ self.Xz
            rows += [CX - self.Sz, CX + self.Sz, self.Sz]  # x − s ≤ x_max, x + s ≥ x_min, s ≥ 0
        self.num_general = 0
        if config.h is not None:
            h = np.atleast_1d(np.asarray(config.h, float))
            if h.ndim != 1 or np.any(np.isnan(h)):
                raise ValueError(f"h must be a vector without NaN; found {config.h!r}")
            F = np.zeros((h.size, n)) if config.F is None else as_matrix("F", config.F, (h.size, n))
            G = np.zeros((h.size, m)) if config.G is None else as_matrix("G", config.G, (h.size, m))
            Fbar, Gbar = scipy.linalg.block_diag(*([F] * N)), scipy.linalg.block_diag(*([G] * N))
            rows.append(Fbar @ self.Xz + Gbar @ self.Uz)
            # Absolute: F x + G u ≤ h about the operating point.
            self._h = np.tile(h - F @ self.x_op - G @ self.u_op, N)
            self._gx = Fbar @ self.Xc + Gbar @ self.Uc
            self.num_general = h.size * N
        if self.form == "sparse":  # x_{k+1} − A x_k − B u_k = 0 (x_1 − B u_0 = A x0)
            shift = np.eye(nx, k=-n)
            dynamics = self.Xz - scipy.linalg.block_diag(*([A] * N)) @ shift @ self.Xz
            dynamics -= scipy.linalg.block_diag(*([B] * N)) @ self.Uz
            rows.append(dynamics)
        self.Aqp = np.vstack(rows)
        # The step data are affine in (δx0, δr, δu_ref): precompute the small maps once.
        self._q_x = 2 * (self.Xz.T @ self.Qbar @ self.Xc + self.Uz.T @ self.Rbar @ self.Uc)
        self._q_r = -2 * self.Xz.T @ self.Qbar  # times the stacked reference r_1..r_N
        self._q_r_tiled = self._q_r @ np.tile(np.eye(n), (N, 1))
        self._q_u = -2 * self.Uz.T @ self.Rbar @ np.tile(np.eye(m), (N, 1))
        self._q_s = config.slack_weight * self.Sz.sum(axis=0)
        self._cx = self.Csel @ self.Xc
        self._layout()
        self._workspace = None
        if config.solver == "fista" and (self.has_rate or ns or self.num_general):
            raise ValueError("the fista solver handles input boxes only; use daqp or osqp")

    def _maps(self, A, B, P_dare):
        """Selectors of the chosen form: U = Uz z + Uc δx0, S = Sz z, X = Xz z + Xc δx0."""
        n, m, N, ns = self.n, self.m, self.N, self.num_slack
        nu, nx = N * m, N * n
        closed = A - B @ self.K if self.form == "prestabilised" else A
        powers = [np.linalg.matrix_power(closed, k) for k in range(N + 1)]
        Gamma = np.zeros((nx, nu))
        for k in range(N):
            for j in range(k + 1):
                Gamma[k * n : (k + 1) * n, j * m : (j + 1) * m] = powers[k - j] @ B
        Phi = np.vstack(powers[1:])
        nz = nu + ns + (nx if self.form == "sparse" else 0)
        self.Sz = np.eye(ns, nz, k=nu)
        self.Uz, self.Uc = np.eye(nu, nz), np.zeros((nu, n))
        if self.form == "sparse":
            self.Xz, self.Xc = np.eye(nx, nz, k=nu + ns), np.zeros((nx, n))
            return
        self.Xz, self.Xc = np.hstack([Gamma, np.zeros((nx, ns))]), Phi
        if self.form == "prestabilised":  # u_k = −K δx_k + v_k, δx_0 = δx0
            states_z = np.vstack([np.zeros((n, nz)), self.Xz[:-n]])
            states_c = np.vstack([np.eye(n), Phi[:-n]])
            self.Uz = self.Uz - scipy.linalg.block_diag(*([self.K] * N)) @ states_z
            self.Uc = -scipy.linalg.block_diag(*([self.K] * N)) @ states_c

    def _layout(self):
        """Constant parts of the bounds and the slices that depend on (x0, u_prev)."""
        N, n, m, ns = self.N, self.n, self.m, self.num_slack
        du_min, du_max = self.u_min - self.u_op, self.u_max - self.u_op
        lo, hi, at = [np.tile(du_min, N)], [np.tile(du_max, N)], N * m
        self._rate = self._states = self._general = self._dynamics = None
        if self.has_rate:
            lo.append(np.tile(-self.du_max, N))
            hi.append(np.tile(self.du_max, N))
            self._rate, at = at, at + N * m
        if ns:
            dx_min, dx_max = self.x_min - self.x_op, self.x_max - self.x_op
            lo += [np.full(ns, -np.inf), np.tile(dx_min[self.soft], N), np.zeros(ns)]
            hi += [np.tile(dx_max[self.soft], N), np.full(ns, np.inf), np.full(ns, np.inf)]
            self._states, at = at, at + 3 * ns
        if self.num_general:
            lo.append(np.full(self.num_general, -np.inf))
            hi.append(self._h.copy())
            self._general, at = at, at + self.num_general
        if self.form == "sparse":
            lo.append(np.zeros(N * n))
            hi.append(np.zeros(N * n))
            self._dynamics = at
        self._lo0, self._hi0 = np.concatenate(lo), np.concatenate(hi)
        self.equality = np.zeros(self._lo0.size, bool)
        if self._dynamics is not None:
            self.equality[self._dynamics :] = True

    def qp(self, x0, r=None, u_ref=None, u_prev=None):
        """(q, l, u) of ½ zᵀPz + qᵀz s.t. l ≤ A z ≤ u for this step (P and A are fixed).

        ``x0`` (n) the state, ``r`` the target state (n, or N×n previewed; default
        ``x_op``), ``u_ref`` the input the cost pulls to (m, default ``u_op``), ``u_prev``
        the input applied last (m; ``None``: the first rate limit is free).
        """
        N, n, m, ns = self.N, self.n, self.m, self.num_slack
        dx0 = check_vector("x0", x0, n) - self.x_op
        q = self._q_x @ dx0 + self._q_s
        if r is not None:
            r = np.asarray(r, float)
            if r.shape == (n,):
                q = q + self._q_r_tiled @ (r - self.x_op)
            elif r.shape == (N, n):  # a previewed reference trajectory
                q = q + self._q_r @ (r - self.x_op).ravel()
            else:
                raise ValueError(f"r must have shape ({n},) or ({N}, {n}); found {r.shape}")
        if u_ref is not None:
            q = q + self._q_u @ (check_vector("u_ref", u_ref, m) - self.u_op)
        if u_prev is not None:
            u_prev = check_vector("u_prev", u_prev, m)
        lo, hi = self._lo0.copy(), self._hi0.copy()
        cu = self.Uc @ dx0
        lo[: N * m] -= cu
        hi[: N * m] -= cu
        if self._rate is not None:
            rate = slice(self._rate, self._rate + N * m)
            du = self.D @ cu
            lo[rate] -= du
            hi[rate] -= du
            first = slice(self._rate, self._rate + m)
            if u_prev is None:  # no previous input: the first step is free
                lo[first], hi[first] = -np.inf, np.inf
            else:
                lo[first] += u_prev - self.u_op
                hi[first] += u_prev - self.u_op
        if self._states is not None:
            cx = self._cx @ dx0
            hi[self._states : self._states + ns] -= cx
            lo[self._states + ns : self._states + 2 * ns] -= cx
        if self._general is not None:
            hi[self._general : self._general + self.num_general] -= self._gx @ dx0
        if self._dynamics is not None:
            lo[self._dynamics : self._dynamics + n] = hi[self._dynamics : self._dynamics + n] = (
                self.A @ dx0
            )
        return q, lo, hi

    def inputs(self, z, x0) -> np.ndarray:
        """The absolute input sequence (N×m) of a solution z for the state x0."""
        dx0 = check_vector("x0", x0, self.n) - self.x_op
        U = self.Uz @ np.asarray(z, float) + self.Uc @ dx0
        return (U.reshape(self.N, self.m) + self.u_op).copy()

    def slacks(self, z) -> np.ndarray:
        return self.Sz @ np.asarray(z, float)

    def shift(self, z):
        """Primal warm start for the next step: the decision sequences moved one step
        (the prestabilised form continues with v = 0, the LQR law)."""
        z = np.asarray(z, float)
        out = z.copy()
        nu = self.N * self.m
        values = z[:nu]
        tail = np.zeros(self.m) if self.form == "prestabilised" else values[-self.m :]
        out[:nu] = np.concatenate([values[self.m :], tail])
        if self.form == "sparse":
            x = z[nu + self.num_slack :]
            out[nu + self.num_slack :] = np.concatenate([x[self.n :], x[-self.n :]])
        return out

    # --- solving ---------------------------------------------------------------------

    def workspace(self):
        """A new solver workspace for this QP (factorisations of the fixed matrices)."""
        return _WORKSPACES[self.config.solver](self)

    def solve(self, x0, r=None, u_ref=None, u_prev=None, warm=None, workspace=None):
        """One MPC step: an :class:`MpcSolution`. ``warm`` is the previous solution's
        ``warm``; ``workspace`` defaults to one this QP keeps (a cache: the result does
        not depend on what it solved before)."""
        q, lo, hi = self.qp(x0, r, u_ref, u_prev)
        if np.any(lo > hi + 1e-12) or self._first_step_impossible(u_prev):
            return MpcSolution("infeasible", None, None, 0, 0.0, None)
        if workspace is None:
            if self._workspace is None:
                self._workspace = self.workspace()
            workspace = self._workspace
        start = time.perf_counter()
        z, y, status, iterations = workspace.solve(q, lo, hi, warm)
        seconds = time.perf_counter() - start
        if z is None or not np.all(np.isfinite(z)):
            status = "infeasible" if status == "infeasible" else "failed"
            return MpcSolution(status, None, None, iterations, seconds, None)
        return MpcSolution(
            status, self.inputs(z, x0), self.slacks(z), iterations, seconds, (self.shift(z), y)
        )

    def _first_step_impossible(self, u_prev) -> bool:
        """No u_0 meets both the box and the rate limit around ``u_prev``."""
        if u_prev is None or not self.has_rate:
            return False
        u_prev = np.asarray(u_prev, float)
        low = np.maximum(self.u_min, u_prev - self.du_max)
        return bool(np.any(low > np.minimum(self.u_max, u_prev + self.du_max) + 1e-12))

    def solve_exact(self, x0, r=None, u_ref=None, u_prev=None, *, polish=True) -> MpcSolution:
        """The same QP solved by an interior-point method (Clarabel, tolerances 1e-10),
        then (``polish``) made exact on its active set (see :meth:`_polish`)."""
        import clarabel

        q, lo, hi = self.qp(x0, r, u_ref, u_prev)
        if np.any(lo > hi + 1e-12):
            raise ValueError("the hard constraints cannot be met (l > u)")
        equal = np.isfinite(lo) & (lo == hi)
        upper = np.isfinite(hi) & ~equal
        lower = np.isfinite(lo) & ~equal
        G = np.vstack([self.Aqp[equal], self.Aqp[upper], -self.Aqp[lower]])
        b = np.concatenate([hi[equal], hi[upper], -lo[lower]])
        cones = [clarabel.NonnegativeConeT(int(upper.sum() + lower.sum()))]
        if equal.any():
            cones.insert(0, clarabel.ZeroConeT(int(equal.sum())))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
        settings.tol_ktratio = 1e-8
        result = clarabel.DefaultSolver(
            sp.csc_matrix(np.triu(self.P)), q, sp.csc_matrix(G), b, cones, settings
        ).solve()
        if str(result.status) != "Solved":
            raise ValueError(f"the exact solver failed: {result.status}")
        # An active set from complementarity (a constraint is active when its multiplier
        # exceeds its slack), in the rows of (lo, hi).
        dual, gap = np.array(result.z), np.array(result.s)
        ne, nh = int(equal.sum()), int(upper.sum())
        guess_lo, guess_hi = equal.copy(), np.zeros_like(equal)
        guess_hi[np.flatnonzero(upper)] = dual[ne : ne + nh] > gap[ne : ne + nh]
        guess_lo[np.flatnonzero(lower)] = dual[ne + nh :] > gap[ne + nh :]
        z = np.array(result.x)
        if polish:
            z = self._polish(z, q, lo, hi, (guess_lo, guess_hi))
        return MpcSolution(
            "solved", self.inputs(z, x0), self.slacks(z), result.iterations, 0.0, None
        )

    def _polish(self, z, q, lo, hi, guess):
        """The interior point's answer made exact: the KKT system of the constraints it
        leaves active (from complementarity, or within thresholds of their bounds),
        solved directly. The first candidate that is feasible (to 1e-9) with multipliers
        of the right signs (non-negative least squares, so that degenerate active sets
        are certified too) is the optimum; if none is, the interior point's answer
        stands."""
        Az = self.Aqp @ z
        scale = 1.0 + np.abs(Az)
        near = [(Az - lo <= t * scale, hi - Az <= t * scale) for t in (1e-4, 1e-6, 1e-8)]
        for at_lo, at_hi in [guess, *near]:
            at_lo = at_lo & np.isfinite(lo)
            at_hi = at_hi & np.isfinite(hi) & ~at_lo
            active = at_lo | at_hi
            A_act, b_act = self.Aqp[active], np.where(at_lo, lo, hi)[active]
            nz, na = z.size, A_act.shape[0]
            kkt = np.block([[self.P, A_act.T], [A_act, np.zeros((na, na))]])
            rhs = np.concatenate([-q, b_act])
            try:
                candidate = np.linalg.solve(kkt, rhs)[:nz]
            except np.linalg.LinAlgError:  # dependent active rows: any consistent solution
                candidate = np.linalg.lstsq(kkt, rhs, rcond=None)[0][:nz]
            Ac = self.Aqp @ candidate
            if np.any(Ac < lo - 1e-9 * scale) or np.any(Ac > hi + 1e-9 * scale):
                continue
            # −(P z + q) = Σ λ_i a_i with λ ≥ 0 on upper bounds, ≤ 0 on lower ones, free on
            # equalities: a non-negative least-squares fit over signed columns.
            gradient = self.P @ candidate + q
            equal = (lo == hi)[active]
            columns = np.hstack(
                [(A_act * np.where(at_hi[active], 1.0, -1.0)[:, None]).T, A_act[equal].T]
            )
            residual = (
                scipy.optimize.nnls(columns, -gradient)[1] if na else np.linalg.norm(gradient)
            )
            if residual <= 1e-8 * (1.0 + np.linalg.norm(q)):
                return candidate
        return z


# --- solver workspaces: each solve is a function of (q, l, u, warm) only -------------------


class DaqpWorkspace:
    """daqp's dual active set on a dense QP ``min ½zᵀPz + qᵀz, l ≤ A z ≤ u``: rows that
    bound one variable (a single coefficient 1) are its simple bounds, the rows flagged
    ``equality`` are equalities. Every solve starts cold (measured on the cart-pole:
    a start from the constraints active at the shifted previous solution took twice
    the iterations, since daqp rebuilds the active set's factorisation one constraint
    at a time either way), so a solve depends on its data only. ``solve`` may replace
    the values of A (same shape and unit rows), e.g. for an LTV model."""

    def __init__(self, P, A, equality, config: MpcConfig):
        A = np.asarray(A, float)
        nonzero = A != 0
        unit = (nonzero.sum(axis=1) == 1) & (np.abs(A).sum(axis=1) == 1) & (A.max(axis=1) == 1)
        unit &= ~equality
        self.nz = A.shape[1]
        self.bound_rows = np.flatnonzero(unit)
        self.bound_cols = np.argmax(nonzero[unit], axis=1)
        self.general = np.flatnonzero(~unit)
        self.G = np.ascontiguousarray(A[self.general])
        self.sense0 = np.zeros(self.nz + self.general.size, np.int32)
        self.sense0[self.nz :][equality[self.general]] = 5
        self.model = daqp.Model()
        big = np.full(self.sense0.size, _BIG)
        self.model.setup(
            np.ascontiguousarray(P), np.zeros(self.nz), self.G, big, -big, self.sense0.copy()
        )
        settings = {"iter_limit": config.max_iter or 4 * A.shape[0]}
        if config.time_limit is not None:
            settings["time_limit"] = config.time_limit
        self.model.settings = settings

    def _bounds(self, lo, hi):
        lb, ub = np.full(self.nz, -_BIG), np.full(self.nz, _BIG)
        np.maximum.at(lb, self.bound_cols, np.maximum(lo[self.bound_rows], -_BIG))
        np.minimum.at(ub, self.bound_cols, np.minimum(hi[self.bound_rows], _BIG))
        g_lo = np.maximum(lo[self.general], -_BIG)
        g_hi = np.minimum(hi[self.general], _BIG)
        return np.concatenate([lb, g_lo]), np.concatenate([ub, g_hi])

    def solve(self, q, lo, hi, warm=None, A=None):
        if A is not None:
            self.G = np.ascontiguousarray(np.asarray(A, float)[self.general])
            self.model.update(A=self.G)
        lower, upper = self._bounds(lo, hi)
        if np.any(lower > upper + 1e-12):  # two bounds of one variable cross (box and rate)
            return None, None, "infeasible", 0
        self.model.update(f=q, bupper=upper, blower=lower, sense=self.sense0.copy())
        x, _, flag, info = self.model.solve()
        iterations = int(info["iterations"])
        if flag in (1, 2):
            return np.array(x), np.array(info["lam"]), "solved", iterations
        return None, None, "infeasible" if flag == -1 else "failed", iterations


def _daqp(qp: MpcQp) -> DaqpWorkspace:
    return DaqpWorkspace(qp.P, qp.Aqp, qp.equality, qp.config)


class _Proxsuite:
    """ProxQP's sparse backend on a persistent workspace: the matrices (and their
    preconditioner) are set once, each step updates the vectors, forgets the last
    solve's proximal parameters and starts from the warm (x, y, z) — or from zero."""

    LIVE: ClassVar[weakref.WeakSet] = weakref.WeakSet()

    def __init__(self, qp: MpcQp):
        from proxsuite import proxqp

        if not _Proxsuite.LIVE:  # free the solvers before the interpreter shuts down:
            atexit.register(_Proxsuite.release)  # nanobind reports live ones as leaks
        _Proxsuite.LIVE.add(self)
        self.proxqp = proxqp
        eq = qp.equality
        self.eq = eq
        n, n_eq, n_in = qp.P.shape[0], int(eq.sum()), int((~eq).sum())
        self.solver = proxqp.sparse.QP(n, n_eq, n_in)
        s = self.solver.settings
        s.eps_abs, s.eps_rel, s.verbose = qp.config.tolerance, 0.0, False
        s.max_iter = qp.config.max_iter or ITERATIVE_MAX_ITER
        s.initial_guess = proxqp.InitialGuess.WARM_START
        self.solver.init(
            sp.csc_matrix(qp.P),
            np.zeros(n),
            sp.csc_matrix(qp.Aqp[eq]),
            np.zeros(n_eq),
            sp.csc_matrix(qp.Aqp[~eq]),
            np.full(n_in, -_BIG),
            np.full(n_in, _BIG),
        )
        self.sizes = (n, n_eq, n_in)

    @staticmethod
    def release():
        for workspace in list(_Proxsuite.LIVE):
            workspace.solver = None

    def solve(self, q, lo, hi, warm):
        proxqp, eq = self.proxqp, self.eq
        lo_in, hi_in = np.maximum(lo[~eq], -_BIG), np.minimum(hi[~eq], _BIG)
        self.solver.update(g=q, b=hi[eq], l=lo_in, u=hi_in, update_preconditioner=False)
        self.solver.cleanup()  # forget the last solve's proximal parameters
        if warm is None:
            x, y, z = (np.zeros(size) for size in self.sizes)
        else:
            x, (y, z) = warm[0], warm[1]
        self.solver.solve(x, y, z)
        result = self.solver.results
        # Its infeasibility flag fires on feasible MPC QPs (seen with rate limits and a
        # soft bound): not a certificate here, a failed solve.
        status = {
            proxqp.QPSolverOutput.PROXQP_SOLVED: "solved",
            proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: "inaccurate",
        }.get(result.info.status, "failed")
        if status == "failed":
            return None, None, status, int(result.info.iter)
        return (
            np.array(result.x),
            (np.array(result.y), np.array(result.z)),
            status,
            result.info.iter,
        )


class _Osqp:
    """OSQP with polishing on a persistent workspace. Its adaptive step size ρ is reset
    before each solve (and adapted every 25 iterations, not on a time fraction), and it
    starts from the warm (x, y) or from zero: a solve does not depend on the last one."""

    RHO = 0.1

    def __init__(self, qp: MpcQp):
        self.P = sp.csc_matrix(np.triu(qp.P))
        self.A = sp.csc_matrix(qp.Aqp)
        self.config = qp.config
        self.solver = None
        self.dirty = False

    def solve(self, q, lo, hi, warm):
        cfg = self.config
        if self.solver is None:
            self.solver = osqp.OSQP()
            self.solver.setup(
                self.P,
                q,
                self.A,
                lo,
                hi,
                verbose=False,
                polishing=True,
                eps_abs=cfg.tolerance,
                eps_rel=cfg.tolerance,
                max_iter=cfg.max_iter or ITERATIVE_MAX_ITER,
                time_limit=1e10 if cfg.time_limit is None else cfg.time_limit,
                warm_starting=True,
                adaptive_rho=True,
                adaptive_rho_interval=25,
                rho=self.RHO,
                check_termination=5,
            )
        else:
            self.solver.update(q=q, l=lo, u=hi)
            if self.dirty:
                self.solver.update_settings(rho=self.RHO)
        if warm is None:
            self.solver.warm_start(x=np.zeros(self.A.shape[1]), y=np.zeros(self.A.shape[0]))
        else:
            self.solver.warm_start(x=warm[0], y=warm[1])
        result = self.solver.solve(raise_error=False)
        self.dirty = result.info.rho_updates > 0
        # 1 solved, 2 solved inaccurate, 3/4 primal infeasible, 7 iteration cap, 8 time.
        status = {1: "solved", 2: "inaccurate", 3: "infeasible", 4: "infeasible"}.get(
            result.info.status_val, "inaccurate" if result.info.status_val in (7, 8) else "failed"
        )
        if status == "infeasible" or result.x is None:
            return None, None, status, int(result.info.iter)
        return np.array(result.x), np.array(result.y), status, int(result.info.iter)


class _Admm:
    """Our ADMM (OSQP's splitting, over-relaxed) with a cached Cholesky factor of
    P + σI + ρAᵀA; ρ = λ_max(P)/3 matches the penalty to the curvature of the cost.
    Stops on OSQP's criteria: ‖Ax − z‖∞ ≤ ε(1 + max(‖Ax‖, ‖z‖)) and
    ‖Px + q + Aᵀy‖∞ ≤ ε(1 + max(‖Px‖, ‖Aᵀy‖, ‖q‖)).
    """

    SIGMA, ALPHA = 1e-6, 1.6

    def __init__(self, qp: MpcQp):
        self.A, self.P, self.config = qp.Aqp, qp.P, qp.config
        self.max_iter = qp.config.max_iter or ITERATIVE_MAX_ITER
        self.rho = np.linalg.eigvalsh(self.P).max() / 3.0
        self.factor = scipy.linalg.cho_factor(
            self.P + self.SIGMA * np.eye(self.P.shape[0]) + self.rho * self.A.T @ self.A
        )

    def solve(self, q, lo, hi, warm):
        A, P, rho, sigma, alpha = self.A, self.P, self.rho, self.SIGMA, self.ALPHA
        x = np.zeros(P.shape[0]) if warm is None else warm[0].copy()
        y = np.zeros(A.shape[0]) if warm is None else warm[1].copy()
        z = np.clip(A @ x, lo, hi)
        eps = self.config.tolerance
        for it in range(1, self.max_iter + 1):
            x_tilde = scipy.linalg.cho_solve(self.factor, sigma * x - q + A.T @ (rho * z - y))
            z_tilde = A @ x_tilde
            x = alpha * x_tilde + (1 - alpha) * x
            z_prev = z
            z = np.clip(alpha * z_tilde + (1 - alpha) * z_prev + y / rho, lo, hi)
            y = y + rho * (alpha * z_tilde + (1 - alpha) * z_prev - z)
            if it % 10 == 0:
                Ax, Px, Aty = A @ x, P @ x, A.T @ y
                primal = np.abs(Ax - z).max()
                dual = np.abs(Px + q + Aty).max()
                if primal <= eps * (1 + max(np.abs(Ax).max(), np.abs(z).max())) and dual <= eps * (
                    1 + max(np.abs(Px).max(), np.abs(Aty).max(), np.abs(q).max())
                ):
                    return x, y, "solved", it
        return x, y, "inaccurate", self.max_iter


class _Fista:
    """Accelerated projected gradient (FISTA with adaptive restart) on the input box;
    step 1/L with L = λ_max(2H). Input boxes only (no rate or state rows)."""

    def __init__(self, qp: MpcQp):
        self.H2, self.config, self.nu = qp.P, qp.config, qp.N * qp.m
        self.max_iter = qp.config.max_iter or ITERATIVE_MAX_ITER
        self.L = np.linalg.eigvalsh(self.H2).max()
        self.rows = qp.Aqp.shape[0]

    def solve(self, q, lo, hi, warm):
        H2, L = self.H2, self.L
        lo_u, hi_u = lo[: self.nu], hi[: self.nu]
        x = np.clip(np.zeros(H2.shape[0]) if warm is None else warm[0], lo_u, hi_u)
        yk, t = x.copy(), 1.0
        for it in range(1, self.max_iter + 1):
            x_next = np.clip(yk - (H2 @ yk + q) / L, lo_u, hi_u)
            if (yk - x_next) @ (x_next - x) > 0:  # momentum points uphill: restart
                t, yk = 1.0, x.copy()
                x_next = np.clip(yk - (H2 @ yk + q) / L, lo_u, hi_u)
            t_next = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
            step = np.abs(x_next - x).max()
            yk = x_next + (t - 1) / t_next * (x_next - x)
            x, t = x_next, t_next
            if step < self.config.tolerance:
                return x, np.zeros(self.rows), "solved", it
        return x, np.zeros(self.rows), "inaccurate", self.max_iter


_WORKSPACES = {
    "daqp": _daqp,
    "proxsuite": _Proxsuite,
    "osqp": _Osqp,
    "admm": _Admm,
    "fista": _Fista,
}


def project_input(u, u_min, u_max, du_max, u_prev=None):
    """``u`` moved into the box ``[u_min, u_max]`` and, if ``u_prev`` is finite, into the
    rate limit ``|u − u_prev| ≤ du_max`` around it (the box wins if they do not meet)."""
    lo, hi = np.array(u_min, float), np.array(u_max, float)
    if u_prev is not None and np.all(np.isfinite(u_prev)):
        lo = np.maximum(lo, np.minimum(u_prev - du_max, hi))
        hi = np.minimum(hi, np.maximum(u_prev + du_max, lo))
    return np.clip(u, lo, hi)


class LinearMpc(LeafSystem):
    """Discrete MPC block.

    .. pydrake_system::

        name: LinearMpc
        input_ports:
        - state
        - reference
        output_ports:
        - control
        - status
        - solve_time
        - iterations

    Every ``period`` [s] the QP is solved for the current ``state`` (n) and
    ``reference`` (the target state, n; with ``preview=True`` the targets of
    the next N steps stacked, N·n; optional — ``x_op`` when unconnected);
    the first input is applied and held. The model is linear about ``(x_op, u_op)``;
    every limit of the :class:`MpcConfig` is absolute. ``status`` is an
    :class:`MpcStatus`, ``solve_time`` [s] (the only output that depends on the
    machine) and ``iterations`` describe the last solve. On a failed solve or a
    non-finite state or reference the previous plan, shifted by one step, is applied
    (then LQR once it runs out); every applied input is within the box and rate limits.
    The plan and the warm start (primal and dual) live in the context's abstract state;
    the solver workspace is a cache of factorisations, so two simulations from fresh
    contexts are bitwise identical.
    """

    def __init__(
        self, A, B, config: MpcConfig, *, period: float, x_op=None, u_op=None, preview=False
    ):
        super().__init__()
        self.qp = MpcQp(A, B, config, x_op=x_op, u_op=u_op)
        self.preview = bool(preview)
        self.period = check_positive("period", period)
        n = self.qp.n
        self.x_op, self.u_op = self.qp.x_op, self.qp.u_op
        self._x = self.DeclareVectorInputPort("state", n)
        self._r = self.DeclareVectorInputPort("reference", n * config.horizon if preview else n)
        u0 = np.clip(self.u_op, self.qp.u_min, self.qp.u_max)
        self._u = self.DeclareDiscreteState(BasicVector(u0))
        self._info = self.DeclareDiscreteState(BasicVector([float(MpcStatus.SOLVED), 0.0, 0.0]))
        self._plan = self.DeclareAbstractState(AbstractValue.Make((None, None, 0)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("control", self._u)
        for name, index in (("status", 0), ("solve_time", 1), ("iterations", 2)):
            self.DeclareVectorOutputPort(
                name,
                1,
                lambda c, out, index=index: out.SetFromVector(
                    [c.get_discrete_state(self._info).GetAtIndex(index)]
                ),
                prerequisites_of_calc={self.xd_ticket()},
            )

    def _project(self, u, u_prev):
        return project_input(u, self.qp.u_min, self.qp.u_max, self.qp.du_max, u_prev)

    def _fallback(self, x, plan, age, u_prev):
        if plan is not None and age + 1 < self.qp.N:
            return self._project(plan[age + 1], u_prev), age + 1
        dx = np.nan_to_num(x - self.x_op, nan=0.0, posinf=0.0, neginf=0.0)
        return self._project(self.u_op - self.qp.K @ dx, u_prev), self.qp.N

    def _update(self, context, state):
        x = self._x.Eval(context)
        N, n = self.qp.N, self.qp.n
        r = self._r.Eval(context) if self._r.HasValue(context) else None
        if r is not None and self.preview:
            r = r.reshape(N, n)
        u_prev = context.get_discrete_state(self._u).CopyToVector()
        plan, warm, age = context.get_abstract_state(self._plan).get_value()
        if not np.all(np.isfinite(x)) or (r is not None and not np.all(np.isfinite(r))):
            u, age = self._fallback(x, plan, age, u_prev)
            code, seconds, iters = MpcStatus.FALLBACK, 0.0, 0
        else:
            solution = self.qp.solve(x, r, None, u_prev, warm)
            seconds, iters = solution.seconds, solution.iterations
            if solution.inputs is not None:
                plan, warm, age = solution.inputs, solution.warm, 0
                u = self._project(plan[0], u_prev)
                ok = solution.status == "solved"
                code = MpcStatus.SOLVED if ok else MpcStatus.INACCURATE
            else:
                u, age = self._fallback(x, plan, age, u_prev)
                infeasible = solution.status == "infeasible"
                code = MpcStatus.INFEASIBLE if infeasible else MpcStatus.FALLBACK
        state.get_mutable_discrete_state(self._u).SetFromVector(u)
        state.get_mutable_discrete_state(self._info).SetFromVector(
            [float(code), seconds, float(iters)]
        )
        state.get_mutable_abstract_state(self._plan).set_value((plan, warm, age))
