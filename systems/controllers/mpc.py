r"""Constrained linear MPC as a Drake block, with a persistent QP workspace.

The problem over the input sequence :math:`U = (u_0, …, u_{N-1})` (condensed:
:math:`X = \Phi x_0 + \Gamma U`) is

.. math::

    \min_{U, s \ge 0}\ \sum_{k=1}^{N} (x_k - r)^\top Q_k (x_k - r)
        + \sum_{k=0}^{N-1} (u_k - u_r)^\top R (u_k - u_r) + \rho\,\mathbf 1^\top s

    u_{min} \le u_k \le u_{max},\quad |u_k - u_{k-1}| \le \Delta u_{max},\quad
    x_{min} - s \le x_k \le x_{max} + s

with :math:`Q_N = P` from the discrete Riccati equation (so that, without
active constraints, the first input is exactly the LQR law). State bounds are
soft with an exact L1 penalty: a state bound never makes the problem
infeasible, and the slack is zero whenever the hard problem is feasible and
ρ exceeds the largest multiplier.

Solvers: ``"osqp"`` (a persistent OSQP workspace: P and A are factorised
once, each step only updates q, l, u and warm-starts from the shifted
previous solution), ``"admm"`` (our own ADMM, same splitting, cached
Cholesky factor) and ``"fista"`` (accelerated projected gradient; input
boxes only). ``solve_exact`` (Clarabel through Drake) is the reference.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.validation import as_matrix, check_choice, check_positive, state_space


class MpcStatus(enum.IntEnum):
    SOLVED = 0
    INACCURATE = 1  # OSQP's "solved inaccurate": its (box-clipped) solution is applied
    FALLBACK = 2  # iteration/time cap or failure: shifted previous plan, else LQR + saturation
    INFEASIBLE = 3  # the hard constraints (inputs, rates) cannot be met: fallback applied


def _vector(name, value, size, fill):
    if value is None:
        return np.full(size, fill)
    v = np.broadcast_to(np.asarray(value, float), (size,)).copy()
    if np.any(np.isnan(v)):
        raise ValueError(f"{name} must not be NaN")
    return v


@dataclass(frozen=True, eq=False)
class MpcConfig:
    """Horizon, weights, limits and solver of a linear MPC (SI units of the model).

    Boxes ``u_min ≤ u ≤ u_max``, rates ``|Δu| ≤ du_max`` (hard), state boxes
    ``x_min ≤ x ≤ x_max`` (soft, weight ``slack_weight`` per unit of violation),
    and general hard constraints ``F x_{k+1} + G u_k ≤ h`` for every step.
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
    solver: str = "osqp"
    max_iter: int = 4000
    time_limit: float = 0.015
    tolerance: float = 1e-7

    def __post_init__(self):
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer; found {self.horizon!r}")
        check_choice("solver", self.solver, ("osqp", "admm", "fista"))
        check_positive("slack_weight", self.slack_weight)
        check_positive("time_limit", self.time_limit)
        check_positive("tolerance", self.tolerance)


CONDENSED_CONDITION_LIMIT = 1e6


class MpcQp:
    """The MPC QP of a discrete model (A, B): built once, solved for many (x0, r, u_prev).

    ``form="condensed"`` keeps only the inputs (and slacks) as variables,
    X = Φx0 + ΓU (the course's formulation, used by ``fista`` and ``admm``);
    ``form="sparse"`` keeps the states too, with the dynamics as equality
    rows: far better conditioned for an unstable plant and a long horizon.
    ``form="auto"`` (OSQP's default) takes the condensed form while its
    Hessian's condition number stays below 1e6, else the sparse one. Both
    give the same optimum.
    """

    def __init__(self, A, B, config: MpcConfig, form: str | None = None):
        A, B, _, _ = state_space(A, B)
        self.A, self.B, self.config = A, B, config
        self.form = form or ("auto" if config.solver == "osqp" else "condensed")
        check_choice("form", self.form, ("auto", "condensed", "sparse"))
        if config.solver == "fista" and self.form != "condensed":
            raise ValueError("the fista solver needs the condensed form")
        n, m, N = A.shape[0], B.shape[1], config.horizon
        self.n, self.m, self.N = n, m, N
        Q = np.eye(n) if config.Q is None else as_matrix("Q", config.Q, (n, n))
        R = np.eye(m) if config.R is None else as_matrix("R", config.R, (m, m))
        if np.linalg.eigvalsh(0.5 * (R + R.T)).min() <= 0:
            raise ValueError("R must be symmetric positive definite")
        P_dare = scipy.linalg.solve_discrete_are(A, B, Q, R)
        self.K = np.linalg.solve(R + B.T @ P_dare @ B, B.T @ P_dare @ A)  # LQR: u = −K x
        self.u_min = _vector("u_min", config.u_min, m, -np.inf)
        self.u_max = _vector("u_max", config.u_max, m, np.inf)
        self.du_max = _vector("du_max", config.du_max, m, np.inf)
        self.x_min = _vector("x_min", config.x_min, n, -np.inf)
        self.x_max = _vector("x_max", config.x_max, n, np.inf)
        if np.any(self.u_min > self.u_max) or np.any(self.x_min > self.x_max):
            raise ValueError("lower bounds must not exceed upper bounds")
        if np.any(self.du_max <= 0):
            raise ValueError(f"du_max must be > 0; found {self.du_max}")
        self.soft = np.flatnonzero(np.isfinite(self.x_min) | np.isfinite(self.x_max))
        nu, nx, ns = N * m, N * n, N * self.soft.size
        self.num_slack = ns
        powers = [np.linalg.matrix_power(A, k) for k in range(N + 1)]
        Gamma = np.zeros((nx, nu))
        for k in range(N):
            for j in range(k + 1):
                Gamma[k * n : (k + 1) * n, j * m : (j + 1) * m] = powers[k - j] @ B
        self.Qbar = scipy.linalg.block_diag(*([Q] * (N - 1) + [P_dare]))
        self.Rbar = scipy.linalg.block_diag(*([R] * N))
        if self.form == "auto":
            # The condensed QP is smaller (faster per iteration) but its Hessian's
            # conditioning grows with the horizon for an unstable plant: switch to the
            # sparse form before it hurts OSQP's accuracy.
            condition = np.linalg.cond(Gamma.T @ self.Qbar @ Gamma + self.Rbar)
            self.form = "condensed" if condition < CONDENSED_CONDITION_LIMIT else "sparse"
        sparse = self.form == "sparse"
        nz = nu + ns + (nx if sparse else 0)
        # Selectors: U = Uz z, S = Sz z, X = Xz z + Xc x0.
        self.Uz = np.eye(nu, nz)
        self.Sz = np.eye(ns, nz, k=nu)
        if sparse:
            self.Xz = np.eye(nx, nz, k=nu + ns)
            self.Xc = np.zeros((nx, n))
        else:
            self.Xz = np.hstack([Gamma, np.zeros((nx, ns))])
            self.Xc = np.vstack(powers[1:])
        eps = 1e-9  # keeps P positive definite in the slacks
        self.P = 2 * (self.Xz.T @ self.Qbar @ self.Xz + self.Uz.T @ self.Rbar @ self.Uz)
        self.P += eps * self.Sz.T @ self.Sz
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
        if config.F is not None or config.G is not None:
            if config.h is None:
                raise ValueError("general constraints need h (F x + G u ≤ h)")
            h = np.atleast_1d(np.asarray(config.h, float))
            F = np.zeros((h.size, n)) if config.F is None else as_matrix("F", config.F, (h.size, n))
            G = np.zeros((h.size, m)) if config.G is None else as_matrix("G", config.G, (h.size, m))
            Fbar, Gbar = scipy.linalg.block_diag(*([F] * N)), scipy.linalg.block_diag(*([G] * N))
            rows.append(Fbar @ self.Xz + Gbar @ self.Uz)
            self._h = np.tile(h, N)
            self._fx = Fbar @ self.Xc
            self.num_general = h.size * N
        if sparse:  # x_{k+1} − A x_k − B u_k = 0 (x_1 − B u_0 = A x0)
            shift = np.eye(nx, k=-n)
            dynamics = self.Xz - scipy.linalg.block_diag(*([A] * N)) @ shift @ self.Xz
            dynamics -= scipy.linalg.block_diag(*([B] * N)) @ self.Uz
            rows.append(dynamics)
        self.Aqp = np.vstack(rows)
        # The step data are affine in (x0, r, u_ref): precompute the small maps once.
        tile_u = np.tile(np.eye(m), (N, 1))
        self._q_x = 2 * self.Xz.T @ self.Qbar @ self.Xc
        self._q_r = -2 * self.Xz.T @ self.Qbar  # times the stacked reference r_1..r_N
        self._q_r_tiled = self._q_r @ np.tile(np.eye(n), (N, 1))
        self._q_u = -2 * self.Uz.T @ self.Rbar @ tile_u
        self._q_s = config.slack_weight * self.Sz.sum(axis=0)
        self._cx = self.Csel @ self.Xc
        self._layout()
        self._osqp = None
        self._admm = None

    def _layout(self):
        """Constant parts of the bounds and the slices that depend on (x0, u_prev)."""
        N, n, m, ns = self.N, self.n, self.m, self.num_slack
        lo, hi, at = [np.tile(self.u_min, N)], [np.tile(self.u_max, N)], N * m
        self._rate = self._states = self._general = self._dynamics = None
        if self.has_rate:
            lo.append(np.tile(-self.du_max, N))
            hi.append(np.tile(self.du_max, N))
            self._rate, at = at, at + N * m
        if ns:
            lo += [np.full(ns, -np.inf), np.tile(self.x_min[self.soft], N), np.zeros(ns)]
            hi += [np.tile(self.x_max[self.soft], N), np.full(ns, np.inf), np.full(ns, np.inf)]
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

    def qp(self, x0, r=None, u_ref=None, u_prev=None):
        """(q, l, u) of ½ zᵀPz + qᵀz s.t. l ≤ A z ≤ u for this step (P and A are fixed).

        Only the pieces that depend on x0, r, u_ref and u_prev are computed.
        """
        N, n, m, ns = self.N, self.n, self.m, self.num_slack
        x0 = np.asarray(x0, float)
        r = np.zeros(n) if r is None else np.asarray(r, float)
        if r.shape == (n,):
            q = self._q_x @ x0 + self._q_r_tiled @ r + self._q_s
        elif r.shape == (N, n):  # a previewed reference trajectory
            q = self._q_x @ x0 + self._q_r @ r.ravel() + self._q_s
        else:
            raise ValueError(f"r must have shape ({n},) or ({N}, {n}); found {r.shape}")
        if u_ref is not None:
            q = q + self._q_u @ np.asarray(u_ref, float)
        lo, hi = self._lo0.copy(), self._hi0.copy()
        if self._rate is not None:
            first = slice(self._rate, self._rate + m)
            if u_prev is None:  # no previous input: the first step is free
                lo[first], hi[first] = -np.inf, np.inf
            else:
                lo[first] += u_prev
                hi[first] += u_prev
        if self._states is not None:
            cx = self._cx @ x0
            hi[self._states : self._states + ns] -= cx
            lo[self._states + ns : self._states + 2 * ns] -= cx
        if self._general is not None:
            hi[self._general : self._general + self.num_general] -= self._fx @ x0
        if self._dynamics is not None:
            lo[self._dynamics : self._dynamics + n] = hi[self._dynamics : self._dynamics + n] = (
                self.A @ x0
            )
        return q, lo, hi

    def inputs(self, z) -> np.ndarray:
        """The input sequence U (N·m) of a solution z."""
        return self.Uz @ np.asarray(z, float)

    def slacks(self, z) -> np.ndarray:
        return self.Sz @ np.asarray(z, float)

    def shift(self, z):
        """Warm start for the next step: input (and state) sequences moved one step."""
        x, y = z
        out = x.copy()
        blocks = [(self.Uz, self.m)] + ([(self.Xz, self.n)] if self.form == "sparse" else [])
        for selector, size in blocks:
            idx = np.flatnonzero(selector.any(axis=0))
            values = x[idx]
            out[idx] = np.concatenate([values[size:], values[-size:]])
        return out, y

    # --- solvers -------------------------------------------------------------------------

    def solve(self, x0, r=None, u_ref=None, u_prev=None, warm=None):
        """Returns (z, status 'solved'|'inaccurate'|'failed', iterations, seconds)."""
        q, lo, hi = self.qp(x0, r, u_ref, u_prev)
        if np.any(lo > hi + 1e-12):
            return None, "infeasible", 0, 0.0
        solver = self.config.solver
        start = time.perf_counter()
        if solver == "osqp":
            z, status, iters = self._solve_osqp(q, lo, hi, warm)
        elif solver == "admm":
            z, status, iters = self._solve_admm(q, lo, hi, warm)
        else:
            z, status, iters = self._solve_fista(q, lo, hi, warm)
        return z, status, iters, time.perf_counter() - start

    def _solve_osqp(self, q, lo, hi, warm):
        cfg = self.config
        if self._osqp is None:
            self._osqp = osqp.OSQP()
            self._osqp.setup(
                sp.csc_matrix(np.triu(self.P)),
                q,
                sp.csc_matrix(self.Aqp),
                lo,
                hi,
                verbose=False,
                polishing=False,
                eps_abs=cfg.tolerance,
                eps_rel=cfg.tolerance,
                max_iter=cfg.max_iter,
                time_limit=cfg.time_limit,
                warm_starting=True,
                adaptive_rho=True,
                rho=1.0,
                check_termination=5,
            )
        else:
            self._osqp.update(q=q, l=lo, u=hi)
        if warm is not None:
            self._osqp.warm_start(x=warm[0], y=warm[1])
        result = self._osqp.solve(raise_error=False)
        value = result.info.status_val
        # 1 solved, 2 solved inaccurate; 3/4 primal infeasible; 7/8 iteration or time cap:
        # a stalled solve is not trusted (the course's pitfall: u off by newtons).
        status = {1: "solved", 2: "inaccurate", 3: "infeasible", 4: "infeasible"}.get(
            value, "failed"
        )
        z = None if result.x is None or not np.all(np.isfinite(result.x)) else (result.x, result.y)
        return z, status, int(result.info.iter)

    def _solve_admm(self, q, lo, hi, warm, sigma=1e-6, alpha=1.6):
        """Our ADMM (OSQP's splitting, over-relaxed) with a cached Cholesky factor of
        P + σI + ρAᵀA; ρ = λ_max(P)/3 matches the penalty to the curvature of the cost.
        Stops on OSQP's criteria: ‖Ax − z‖∞ ≤ ε(1 + max(‖Ax‖, ‖z‖)) and
        ‖Px + q + Aᵀy‖∞ ≤ ε(1 + max(‖Px‖, ‖Aᵀy‖, ‖q‖)).
        """
        A, P = self.Aqp, self.P
        if self._admm is None:
            rho = np.linalg.eigvalsh(P).max() / 3.0
            factor = scipy.linalg.cho_factor(P + sigma * np.eye(P.shape[0]) + rho * A.T @ A)
            self._admm = (factor, rho)
        factor, rho = self._admm
        x = np.zeros(P.shape[0]) if warm is None else warm[0].copy()
        y = np.zeros(A.shape[0]) if warm is None else warm[1].copy()
        z = np.clip(A @ x, lo, hi)
        eps = self.config.tolerance
        for it in range(1, self.config.max_iter + 1):
            x_tilde = scipy.linalg.cho_solve(factor, sigma * x - q + A.T @ (rho * z - y))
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
                    return (x, y), "solved", it
        return (x, y), "failed", self.config.max_iter

    def _solve_fista(self, q, lo, hi, warm):
        """Accelerated projected gradient (FISTA with adaptive restart) on the input box;
        step 1/L with L = λ_max(2H). Input boxes only (no rate or state rows)."""
        if self.has_rate or self.num_slack:
            raise ValueError("the fista solver handles input boxes only; use osqp or admm")
        H2 = self.P
        if self._admm is None:
            self._admm = np.linalg.eigvalsh(H2).max()
        L = self._admm
        lo_u, hi_u = lo[: self.N * self.m], hi[: self.N * self.m]
        x = np.clip(np.zeros(H2.shape[0]) if warm is None else warm[0], lo_u, hi_u)
        yk, t = x.copy(), 1.0
        tol = self.config.tolerance
        for it in range(1, self.config.max_iter + 1):
            x_next = np.clip(yk - (H2 @ yk + q) / L, lo_u, hi_u)
            if (yk - x_next) @ (x_next - x) > 0:  # momentum points uphill: restart
                t, yk = 1.0, x.copy()
                x_next = np.clip(yk - (H2 @ yk + q) / L, lo_u, hi_u)
            t_next = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
            step = np.abs(x_next - x).max()
            yk = x_next + (t - 1) / t_next * (x_next - x)
            x, t = x_next, t_next
            if step < tol:
                return (x, np.zeros(self.Aqp.shape[0])), "solved", it
        return (x, np.zeros(self.Aqp.shape[0])), "failed", self.config.max_iter

    def solve_exact(self, x0, r=None, u_ref=None, u_prev=None) -> np.ndarray:
        """The same QP solved by an interior-point method (Clarabel via Drake)."""
        from pydrake.solvers import ClarabelSolver, MathematicalProgram

        q, lo, hi = self.qp(x0, r, u_ref, u_prev)
        prog = MathematicalProgram()
        z = prog.NewContinuousVariables(self.P.shape[0], "z")
        prog.AddQuadraticCost(self.P, q, z, is_convex=True)
        finite = np.isfinite(lo) | np.isfinite(hi)
        prog.AddLinearConstraint(
            self.Aqp[finite],
            np.where(np.isfinite(lo), lo, -np.inf)[finite],
            np.where(np.isfinite(hi), hi, np.inf)[finite],
            z,
        )
        result = ClarabelSolver().Solve(prog)
        if not result.is_success():
            raise ValueError(f"the exact solver failed: {result.get_solution_result()}")
        return result.GetSolution(z)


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
    the next N steps stacked, N·n; optional — the operating point when
    unconnected);
    the first input is applied and held. ``status`` is an :class:`MpcStatus`,
    ``solve_time`` [s] and ``iterations`` describe the last solve. On a
    failed or stalled solve the previous plan, shifted by one step, is applied
    (then LQR + saturation once it runs out); a non-finite state also falls
    back. The warm start (primal and dual) and the plan live in abstract state.
    """

    def __init__(
        self, A, B, config: MpcConfig, *, period: float, x_op=None, u_op=None, preview=False
    ):
        super().__init__()
        self.qp = MpcQp(A, B, config)
        self.preview = bool(preview)
        self.period = check_positive("period", period)
        n, m = self.qp.n, self.qp.m
        self.x_op = np.zeros(n) if x_op is None else np.asarray(x_op, float)
        self.u_op = np.zeros(m) if u_op is None else np.asarray(u_op, float)
        self._x = self.DeclareVectorInputPort("state", n)
        self._r = self.DeclareVectorInputPort("reference", n * config.horizon if preview else n)
        self._u = self.DeclareDiscreteState(BasicVector(self.u_op.copy()))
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

    def _fallback(self, dx, plan, age):
        m, N = self.qp.m, self.qp.N
        if plan is not None and age + 1 < N:
            return plan[(age + 1) * m : (age + 2) * m], age + 1
        u = np.clip(-self.qp.K @ dx, self.qp.u_min, self.qp.u_max)
        return u, N

    def _update(self, context, state):
        x = self._x.Eval(context)
        r = (
            self._r.Eval(context)
            if self._r.HasValue(context)
            else np.tile(self.x_op, self.qp.N if self.preview else 1)
        )
        if self.preview:
            r = r.reshape(self.qp.N, self.qp.n)
        u_prev = context.get_discrete_state(self._u).CopyToVector() - self.u_op
        plan, warm, age = context.get_abstract_state(self._plan).get_value()
        dx = x - self.x_op
        if not np.all(np.isfinite(dx)):
            du, age = self._fallback(np.zeros_like(dx), plan, age)
            code, seconds, iters = MpcStatus.FALLBACK, 0.0, 0
        else:
            z, status, iters, seconds = self.qp.solve(dx, r - self.x_op, None, u_prev, warm)
            if status == "solved" or (status == "inaccurate" and z is not None):
                plan = self.qp.inputs(z[0]).copy()
                du = np.clip(plan[: self.qp.m], self.qp.u_min, self.qp.u_max)
                warm, age = self.qp.shift(z), 0
                code = MpcStatus.SOLVED if status == "solved" else MpcStatus.INACCURATE
            else:
                du, age = self._fallback(dx, plan, age)
                code = MpcStatus.INFEASIBLE if status == "infeasible" else MpcStatus.FALLBACK
        state.get_mutable_discrete_state(self._u).SetFromVector(self.u_op + du)
        state.get_mutable_discrete_state(self._info).SetFromVector(
            [float(code), seconds, float(iters)]
        )
        state.get_mutable_abstract_state(self._plan).set_value((plan, warm, age))
