r"""Control barrier function (CBF) safety filter: the smallest change to a nominal command
that keeps a robot off its obstacles, solved exactly at every evaluation.

For barriers :math:`h_i(x, t) = d_i(p(x), t) - \mu_i` (the signed distance
:math:`d_i` [m] of a point :math:`p` of the robot to obstacle *i*, less a margin
:math:`\mu_i` [m]) the filter solves the CBF quadratic program of Ames et al.

.. math::

    u^\star = \arg\min_u\ (u - u_{nom})^\top W (u - u_{nom})
    \quad\text{s.t.}\quad
    L_f h_i(x) + L_g h_i(x)\,u + \partial_t h_i + \alpha(h_i(x)) \ge 0\ \ \forall i,
    \qquad u_{min} \le u \le u_{max}

with a class-K function α (:class:`CbfConfig`). Relative degree 2 (a planar double
integrator, a car with a speed state) uses the high-order CBF of Xiao & Belta:
:math:`\psi_0 = h`, :math:`\psi_1 = \dot h + \alpha_1(h)`, constraint
:math:`\dot\psi_1 + \alpha(\psi_1) \ge 0`.

Each model (:class:`UnicycleCbf`, :class:`AckermannCbf`, :class:`AckermannHocbf`,
:class:`DoubleIntegratorCbf`, or a subclass of :class:`CbfModel`: one class per plant)
gives the point, its Jacobian, the input box and any hard linear input constraint; every
model has two QP inputs, and the QP is solved exactly by :func:`solve_cbf_qp` (a
compiled projection onto a convex polygon, enumerating edges and vertices; about 1.5 µs
for 20 barriers). When the barrier rows and the hard limits cannot all hold, the filter
relaxes the barrier rows by the smallest common slack :math:`s^\star` (an exact LP) and,
among the inputs that reach it, takes the one closest to the model's braking command
(status ``RELAXED``).

* :class:`CbfFilter` — the filter as a library (one state or a batch of states, no
  Drake); :meth:`CbfFilter.qp_data` gives the QP in OSQP form for other solvers.
* :class:`SafetyFilter` — the Drake block (ports ``state``, ``command``, ``obstacles`` →
  ``safe_command``, ``status``, ``min_barrier``, ``active``, ``slack``).

References
----------
A. D. Ames, S. Coogan, M. Egerstedt, G. Notomista, K. Sreenath, P. Tabuada, "Control
Barrier Functions: Theory and Applications", ECC 2019. W. Xiao, C. Belta, "Control
Barrier Functions for Systems with High Relative Degree", CDC 2019. Course notes L21,
§04 Sécurité (« Bouclier (safety filter) : modifier au minimum la commande pour rester
dans un ensemble sûr »).
"""

from __future__ import annotations

import enum
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from modelfirst.systems.plants.ackermann import Ackermann
from modelfirst.systems.safety.geometry import (
    MOVING_SIZE,
    GridDistance,
    Obstacles,
    polygon_signed_distance,
    segment_offset,
    signed_distances,
    unit_vector,
)
from modelfirst.systems.validation import as_matrix, check_positive

__all__ = [
    "AckermannCbf",
    "AckermannHocbf",
    "BarrierRows",
    "CbfConfig",
    "CbfFilter",
    "CbfModel",
    "CbfResult",
    "CbfStatus",
    "DoubleIntegratorCbf",
    "QpSolution",
    "SafetyFilter",
    "UnicycleCbf",
    "solve_cbf_qp",
]


class CbfStatus(enum.IntEnum):
    """Value of the :class:`SafetyFilter`'s ``status`` output."""

    PASS = 0  # the nominal command is safe and within the limits: output unchanged
    ACTIVE = 1  # a barrier or a limit binds: the output is the QP's solution
    RELAXED = 2  # barriers + limits infeasible: minimal slack, closest to braking
    INVALID_INPUT = 3  # non-finite state / command / obstacles: braking command


# --- the QP kernel: exact projection onto a convex polygon in the W metric ------------------

_PASS, _ACTIVE, _RELAXED = 0, 1, 2
_REL_TOL = 1e-10  # feasibility tolerance of a unit row, relative to 1 + |rhs|
_DET_MIN = 1e-12  # |det| below which unit rows count as parallel
_BIG = 1e12  # a barrier row that cannot be met (h = -inf) asks for this much


@njit(cache=True)
def _feasible(R, c, x0, x1):
    for k in range(R.shape[0]):
        if not (R[k, 0] * x0 + R[k, 1] * x1 - c[k] <= _REL_TOL * (1.0 + abs(c[k]))):
            return False
    return True


@njit(cache=True)
def _project(R, c, W, Winv, u0, out):
    """Projection of ``u0`` onto ``{u: R u <= c}`` in the W metric (rows of R unit or
    zero). Returns 0 when u0 is feasible (out = u0), 1 when found, -1 when empty."""
    n = R.shape[0]
    violated = np.empty(n, np.int64)
    nv = 0
    for i in range(n):
        if not (R[i, 0] * u0[0] + R[i, 1] * u0[1] - c[i] <= _REL_TOL * (1.0 + abs(c[i]))):
            violated[nv] = i
            nv += 1
    if nv == 0:
        out[0], out[1] = u0[0], u0[1]
        return 0
    # A violated row whose line projection is feasible: that point is the optimum (the
    # projection onto a superset of the polygon, its half-plane, that lies in the polygon).
    for t in range(nv):
        i = violated[t]
        w0 = Winv[0, 0] * R[i, 0] + Winv[0, 1] * R[i, 1]
        w1 = Winv[1, 0] * R[i, 0] + Winv[1, 1] * R[i, 1]
        den = R[i, 0] * w0 + R[i, 1] * w1
        if den <= 0.0:
            continue
        lam = (R[i, 0] * u0[0] + R[i, 1] * u0[1] - c[i]) / den
        p0, p1 = u0[0] - lam * w0, u0[1] - lam * w1
        if _feasible(R, c, p0, p1):
            out[0], out[1] = p0, p1
            return 1
    # Otherwise the optimum is a vertex with at least one violated row (KKT: the distance
    # is Σ λ_k (r_k·u0 − c_k) with λ ≥ 0): the closest feasible one.
    best = np.inf
    for t in range(nv):
        i = violated[t]
        for j in range(n):
            if j == i:
                continue
            det = R[i, 0] * R[j, 1] - R[i, 1] * R[j, 0]
            if abs(det) < _DET_MIN:
                continue
            v0 = (c[i] * R[j, 1] - R[i, 1] * c[j]) / det
            v1 = (R[i, 0] * c[j] - c[i] * R[j, 0]) / det
            if not _feasible(R, c, v0, v1):
                continue
            e0, e1 = v0 - u0[0], v1 - u0[1]
            dist = W[0, 0] * e0 * e0 + (W[0, 1] + W[1, 0]) * e0 * e1 + W[1, 1] * e1 * e1
            if dist < best:
                best = dist
                out[0], out[1] = v0, v1
    return 1 if best < np.inf else -1


@njit(cache=True)
def _triple(x0, x1, x2, y0, y1, y2, z0, z1, z2):
    """x · (y × z): the determinant of the rows x, y, z."""
    return x0 * (y1 * z2 - y2 * z1) - x1 * (y0 * z2 - y2 * z0) + x2 * (y0 * z1 - y1 * z0)


@njit(cache=True)
def _min_slack(R, c, w, out):
    """``min s`` s.t. ``R u − w s <= c``, ``s >= 0``: an LP in (u, s), solved exactly by
    enumerating its vertices (three active rows, one at least relaxed by s; row ``n`` is
    ``s >= 0``), by Cramer's rule. The hard rows (w = 0) hold a bounded set, so a vertex
    is optimal. Returns s* (inf if no vertex was found) and the vertex's u in ``out``."""
    n = R.shape[0]
    A0, A1, A2, C = np.empty(n + 1), np.empty(n + 1), np.empty(n + 1), np.empty(n + 1)
    for q in range(n):
        A0[q], A1[q], A2[q], C[q] = R[q, 0], R[q, 1], -w[q], c[q]
    A0[n], A1[n], A2[n], C[n] = 0.0, 0.0, -1.0, 0.0
    best = np.inf
    for j in range(n + 1):
        for k in range(j + 1, n + 1):
            # Cross products of rows j and k, for the determinant and for s's numerator.
            d0 = A1[j] * A2[k] - A2[j] * A1[k]
            d1 = A2[j] * A0[k] - A0[j] * A2[k]
            d2 = A0[j] * A1[k] - A1[j] * A0[k]
            e0 = A1[j] * C[k] - C[j] * A1[k]
            e1 = C[j] * A0[k] - A0[j] * C[k]
            e2 = A0[j] * A1[k] - A1[j] * A0[k]
            for i in range(j):
                if A2[i] == 0.0 and A2[j] == 0.0 and A2[k] == 0.0:
                    continue  # three hard rows: s is not determined
                det = A0[i] * d0 + A1[i] * d1 + A2[i] * d2
                if abs(det) < _DET_MIN:
                    continue
                s = (A0[i] * e0 + A1[i] * e1 + C[i] * e2) / det
                if not (s >= -_REL_TOL) or not (s < best):
                    continue
                x0 = _triple(C[i], A1[i], A2[i], C[j], A1[j], A2[j], C[k], A1[k], A2[k]) / det
                x1 = _triple(A0[i], C[i], A2[i], A0[j], C[j], A2[j], A0[k], C[k], A2[k]) / det
                ok = True
                for m in range(n):
                    gap = R[m, 0] * x0 + R[m, 1] * x1 - w[m] * s - c[m]
                    if not (gap <= _REL_TOL * (1.0 + abs(c[m]) + w[m] * abs(s))):
                        ok = False
                        break
                if ok:
                    best = s
                    out[0], out[1] = x0, x1
    return max(best, 0.0)


@njit(cache=True)
def _solve_one(R, c, w, W, Winv, u_nom, u_target, out):
    found = _project(R, c, W, Winv, u_nom, out)
    if found >= 0:
        return found, 0.0
    vertex = np.empty(2)
    s = _min_slack(R, c, w, vertex)
    if not np.isfinite(s):  # not reached with a bounded box that holds the brake
        out[0], out[1] = u_target[0], u_target[1]
        return _RELAXED, s
    relaxed = c + w * (s + 1e-9 * (1.0 + s))  # a hair wider: the LP's set has no interior
    if _project(R, relaxed, W, Winv, u_target, out) < 0:
        out[0], out[1] = vertex[0], vertex[1]
    return _RELAXED, s


@njit(cache=True)
def _solve_rows_one(a, b, G, g, lower, upper, W, Winv, u_nom, target, u, active):
    """Normalise barrier rows ``a u >= b - s`` (b = -inf: absent; a = 0: only s >= b),
    hard rows ``G u <= g`` and the box into unit rows, solve, flag the binding barrier
    rows. Returns (code, slack)."""
    K, H = b.shape[0], g.shape[0]
    n = K + H + 4
    R, c, w = np.empty((n, 2)), np.empty(n), np.zeros(n)
    for k in range(K):
        norm = np.sqrt(a[k, 0] ** 2 + a[k, 1] ** 2)
        if b[k] == -np.inf:
            R[k, 0], R[k, 1], c[k] = 0.0, 0.0, np.inf
        elif norm < 1e-12:
            R[k, 0], R[k, 1], c[k], w[k] = 0.0, 0.0, -b[k], 1.0
        else:
            R[k, 0], R[k, 1], c[k], w[k] = -a[k, 0] / norm, -a[k, 1] / norm, -b[k] / norm, 1 / norm
    for k in range(H):
        norm = np.sqrt(G[k, 0] ** 2 + G[k, 1] ** 2)
        norm = norm if norm > 0.0 else 1.0
        R[K + k, 0], R[K + k, 1], c[K + k] = G[k, 0] / norm, G[k, 1] / norm, g[k] / norm
    for k in range(2):
        row = K + H + 2 * k
        R[row, 0], R[row, 1] = 1.0 - k, float(k)
        R[row + 1, 0], R[row + 1, 1] = k - 1.0, -float(k)
        c[row], c[row + 1] = upper[k], -lower[k]
    code, s = _solve_one(R, c, w, W, Winv, u_nom, target, u)
    for k in range(K):
        residual = R[k, 0] * u[0] + R[k, 1] * u[1] - c[k] - w[k] * s
        active[k] = b[k] != -np.inf and abs(residual) <= 1e-8 * (1.0 + abs(c[k]) + w[k] * s)
    return code, s


@njit(cache=True)
def _solve_rows_batch(a, b, G, g, lower, upper, W, Winv, u_nom, target, u, slack, code, active):
    for i in range(b.shape[0]):
        code[i], slack[i] = _solve_rows_one(
            a[i], b[i], G[i], g[i], lower, upper, W, Winv, u_nom[i], target[i], u[i], active[i]
        )


@njit(cache=True)
def _filter_kernel(
    p,
    J,
    pdot,
    second_order,
    circles,
    edges,
    offsets,
    segments,
    extra_d,
    extra_g,
    moving,
    margins,
    gamma,
    gamma1,
    G,
    g,
    lower,
    upper,
    W,
    Winv,
    u_nom,
    target,
    u,
    slack,
    code,
    active,
    h,
):
    """Barrier rows with linear class-K functions (α(h) = γ h, α₁(h) = γ₁ h) and the QP,
    fused: the same rows as :meth:`CbfFilter.rows`. Columns: static circles, polygons
    (``edges``, ``offsets`` of :meth:`Obstacles.packed`), segments, ``extra`` (the grid),
    moving circles (x, y, r, vx, vy)."""
    B, nc, npoly, ns = p.shape[0], circles.shape[0], offsets.shape[0] - 1, segments.shape[0]
    ne, nm = extra_d.shape[1], moving.shape[1]
    first_extra = nc + npoly + ns
    first_moving = first_extra + ne
    K = first_moving + nm
    a, b = np.empty((K, 2)), np.empty(K)
    for i in range(B):
        px, py = p[i, 0], p[i, 1]
        for k in range(K):
            present, is_circle = True, False
            vo0, vo1, rho = 0.0, 0.0, 0.0
            if k < nc or k >= first_moving:
                if k < nc:
                    cx, cy, r = circles[k, 0], circles[k, 1], circles[k, 2]
                else:
                    q = k - first_moving
                    cx, cy, r = moving[i, q, 0], moving[i, q, 1], moving[i, q, 2]
                    vo0, vo1 = moving[i, q, 3], moving[i, q, 4]
                    present = r > 0.0
                rho, g0, g1 = unit_vector(px - cx, py - cy)
                d, is_circle = rho - r, True
            elif k < nc + npoly:
                q = k - nc
                d, g0, g1 = polygon_signed_distance(px, py, edges, offsets[q], offsets[q + 1])
            elif k < first_extra:
                q = k - nc - npoly
                vx, vy = segment_offset(
                    px,
                    py,
                    segments[q, 0, 0],
                    segments[q, 0, 1],
                    segments[q, 1, 0],
                    segments[q, 1, 1],
                )
                d, g0, g1 = unit_vector(vx, vy)
            else:
                q = k - first_extra
                d, g0, g1 = extra_d[i, q], extra_g[i, q, 0], extra_g[i, q, 1]
            hk = d - margins[k]
            a[k, 0] = g0 * J[i, 0, 0] + g1 * J[i, 1, 0]
            a[k, 1] = g0 * J[i, 0, 1] + g1 * J[i, 1, 1]
            if not second_order:
                bk = -gamma * hk + (g0 * vo0 + g1 * vo1)
            else:
                r0, r1 = pdot[i, 0] - vo0, pdot[i, 1] - vo1
                h_dot = g0 * r0 + g1 * r1
                kappa = 0.0
                if is_circle and rho > 0.0:
                    kappa = (r0 * r0 + r1 * r1 - h_dot * h_dot) / rho
                bk = -kappa - gamma1 * h_dot - gamma * (h_dot + gamma1 * hk)
            if np.isnan(bk) or bk > _BIG:
                bk = _BIG
            if not present:
                bk = -np.inf
            b[k] = bk
            h[i, k] = hk if present else np.inf
        code[i], slack[i] = _solve_rows_one(
            a, b, G[i], g[i], lower, upper, W, Winv, u_nom[i], target[i], u[i], active[i]
        )


def _solve_rows(W, u_nom, a, b, G, g, lower, upper, target):
    """The batch solve behind :func:`solve_cbf_qp` and :meth:`CbfFilter.rows`' path."""
    W = np.ascontiguousarray(W, float)
    B, K = b.shape
    u, slack, code = np.empty((B, 2)), np.empty(B), np.empty(B, np.int64)
    active = np.empty((B, K), np.bool_)
    _solve_rows_batch(
        np.ascontiguousarray(a, float),
        np.ascontiguousarray(b, float),
        np.ascontiguousarray(G, float),
        np.ascontiguousarray(g, float),
        np.ascontiguousarray(lower, float),
        np.ascontiguousarray(upper, float),
        W,
        np.linalg.inv(W),
        np.ascontiguousarray(u_nom, float),
        np.ascontiguousarray(target, float),
        u,
        slack,
        code,
        active,
    )
    return u, slack, code, active


@dataclass(frozen=True, eq=False)
class QpSolution:
    """One CBF QP: ``u`` (2,), ``slack`` (≥ 0, the common relaxation of the barrier rows),
    ``status`` (PASS: u = u_nom; ACTIVE; RELAXED) and ``active`` (K,) bool (barrier rows
    holding with equality at u, relaxed by the slack)."""

    u: np.ndarray
    slack: float
    status: CbfStatus
    active: np.ndarray


def solve_cbf_qp(W, u_nom, A, b, u_min, u_max, *, G=None, g=None, target=None) -> QpSolution:
    r"""Solve the 2-input CBF QP exactly.

    .. math::

        \min_u (u - u_{nom})^\top W (u - u_{nom}) \quad\text{s.t.}\quad
        A u \ge b,\quad G u \le g,\quad u_{min} \le u \le u_{max}

    ``A`` (K, 2), ``b`` (K,) are the barrier rows (``b = -inf``: absent), ``G`` (H, 2),
    ``g`` (H,) hard rows, the box finite. If the set is empty, the barrier rows are
    relaxed to :math:`A u \ge b - s` with the smallest :math:`s^\star \ge 0` for which
    the hard rows and the box can hold (an LP), and ``u`` is the point of that set
    closest (in W) to ``target`` (default ``u_nom``); the hard rows and the box must
    then be feasible together.

    Exact: the optimum of a strictly convex QP in the plane is the unconstrained point,
    the projection onto one violated row, or a vertex of two rows (one of them violated);
    the candidates are enumerated in compiled code, the first feasible edge projection
    being optimal and otherwise the closest feasible vertex.

    Example
    -------
    >>> s = solve_cbf_qp(np.eye(2), [1.0, 0.0], [[-1.0, 0.0]], [-0.5], [-2, -2], [2, 2])
    >>> s.u.tolist(), s.status.name
    ([0.5, 0.0], 'ACTIVE')
    """
    W = as_matrix("W", W, (2, 2))
    if not np.allclose(W, W.T) or np.linalg.eigvalsh(0.5 * (W + W.T)).min() <= 0:
        raise ValueError("W must be symmetric positive definite")
    u_nom = np.asarray(u_nom, float).reshape(2)
    A = np.asarray(A, float).reshape(-1, 2)
    b = np.asarray(b, float).reshape(len(A))
    G = np.zeros((0, 2)) if G is None else np.asarray(G, float).reshape(-1, 2)
    g = np.zeros(0) if g is None else np.asarray(g, float).reshape(len(G))
    lower, upper = np.asarray(u_min, float).reshape(2), np.asarray(u_max, float).reshape(2)
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError(f"the box must be finite; found {lower}, {upper}")
    target = u_nom if target is None else np.asarray(target, float).reshape(2)
    u, slack, code, active = _solve_rows(
        W, u_nom[None], A[None], b[None], G[None], g[None], lower, upper, target[None]
    )
    return QpSolution(u[0], float(slack[0]), CbfStatus(int(code[0])), active[0])


# --- class-K functions and the configuration -------------------------------------------------

_PROBE = np.array([-2.0, -0.5, -0.1, 0.0, 0.1, 0.5, 2.0, 10.0])


@dataclass(frozen=True)
class _ClassK:
    gain: float | None
    fn: Callable | None = None
    derivative: Callable | None = None

    def __call__(self, h):
        return self.gain * h if self.gain is not None else np.asarray(self.fn(h), float)

    def slope(self, h):
        if self.gain is not None:
            return np.full_like(h, self.gain)
        return np.asarray(self.derivative(h), float)


def _class_k(name: str, alpha, derivative=None, *, needs_derivative=False) -> _ClassK:
    """A gain γ > 0 (α(h) = γ h) or a vectorised callable, checked to be (extended) class
    K at a few points: finite, α(0) = 0, strictly increasing."""
    if isinstance(alpha, numbers.Real) and not isinstance(alpha, bool):
        return _ClassK(check_positive(name, alpha))
    if not callable(alpha):
        raise TypeError(f"{name} must be a positive gain or a callable; found {alpha!r}")
    values = np.asarray(alpha(_PROBE.copy()), float)
    if values.shape != _PROBE.shape or not np.all(np.isfinite(values)):
        raise ValueError(
            f"{name} must map an array of shape {_PROBE.shape} to finite values of the same "
            f"shape; found {values.shape}"
        )
    if abs(values[3]) > 1e-12 or not np.all(np.diff(values) > 0):
        raise ValueError(
            f"{name} must be an extended class-K function (α(0) = 0, strictly increasing); "
            f"found {values.tolist()} at h = {_PROBE.tolist()}"
        )
    if needs_derivative:
        if not callable(derivative):
            raise TypeError(f"a callable {name} needs {name}_derivative (a callable)")
        slopes = np.asarray(derivative(_PROBE.copy()), float)
        if slopes.shape != _PROBE.shape or not np.all(np.isfinite(slopes) & (slopes >= 0)):
            raise ValueError(f"{name}_derivative must be finite and >= 0; found {slopes}")
    return _ClassK(None, alpha, derivative)


@dataclass(frozen=True, eq=False)
class CbfConfig:
    r"""Gains, margin and weights of a CBF safety filter.

    Parameters
    ----------
    alpha : float or callable
        Class-K function of the CBF condition (the last one, :math:`\alpha_2`, of a
        high-order CBF): a gain γ > 0 [1/s] for :math:`\alpha(h) = \gamma h`, or a
        vectorised callable, extended class K (α(0) = 0, strictly increasing, checked at a
        few points). Larger: the robot may approach faster.
    alpha1 : float or callable
        :math:`\alpha_1` of the high-order CBF :math:`\psi_1 = \dot h + \alpha_1(h)`
        (relative-degree-2 models only) [1/s]. A callable needs ``alpha1_derivative``.
    alpha1_derivative : callable, optional
        :math:`\alpha_1'(h)` (vectorised), for a callable ``alpha1``.
    margin : float
        Extra clearance [m] beyond the model's own margin (robot radius + look-ahead).
    weights : None, (2,) or (2, 2)
        W of the objective, in the model's QP inputs (default the identity); a vector is
        a diagonal. For :class:`AckermannCbf` the inputs are (v [m/s], ω [rad/s]).
    """

    alpha: float | Callable = 1.0
    alpha1: float | Callable = 1.0
    alpha1_derivative: Callable | None = None
    margin: float = 0.0
    weights: object = None
    _alpha: _ClassK = field(init=False, repr=False)
    _alpha1: _ClassK = field(init=False, repr=False)
    _W: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "_alpha", _class_k("alpha", self.alpha))
        object.__setattr__(
            self,
            "_alpha1",
            _class_k("alpha1", self.alpha1, self.alpha1_derivative, needs_derivative=True),
        )
        check_positive("margin", self.margin, allow_zero=True)
        if self.weights is None:
            W = np.eye(2)
        else:
            W = np.asarray(self.weights, float)
            if W.shape == (2,):
                if not np.all(np.isfinite(W) & (W > 0)):
                    raise ValueError(f"weights must be finite and > 0; found {W}")
                W = np.diag(W)
            W = as_matrix("weights", W, (2, 2))
            if not np.allclose(W, W.T) or np.linalg.eigvalsh(0.5 * (W + W.T)).min() <= 0:
                raise ValueError(f"weights must be symmetric positive definite; found {W}")
            W = 0.5 * (W + W.T)
        object.__setattr__(self, "_W", W)

    @property
    def W(self) -> np.ndarray:
        return self._W.copy()


# --- models -------------------------------------------------------------------------------


class CbfModel:
    r"""What the filter needs from a plant: one class per plant.

    The barrier point :math:`p(x)` [m] (world frame) moves as
    :math:`\dot p = J(x) u` (relative degree 1) or :math:`\ddot p = J(x) u`
    (relative degree 2) (:meth:`kinematics`), ``u`` the two QP inputs
    (:meth:`qp_input` maps a command onto them, :meth:`command` maps back). Subclasses set
    ``state_size``, ``command_size`` and ``relative_degree`` and implement the methods
    below; every method takes a batch ``(B, n)`` and returns batches.
    """

    state_size: int = 3
    command_size: int = 2
    relative_degree: int = 1

    @property
    def margin(self) -> float:
        """Clearance [m] the point needs so that the whole robot is clear."""
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The QP inputs' box (finite; it must hold :meth:`brake`)."""
        raise NotImplementedError

    def kinematics(self, x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The barrier point p (B, 2) [m], J (B, 2, 2) with ṗ = J u (relative degree 1)
        or p̈ = J u (relative degree 2), and ṗ (B, 2) [m/s] (zeros for relative degree 1)."""
        raise NotImplementedError

    def qp_input(self, x, command) -> np.ndarray:
        return np.array(command, float)

    def command(self, x, u, command) -> np.ndarray:
        """The command (B, command_size) giving the QP inputs ``u``."""
        return np.array(u, float)

    def admissible(self, command) -> np.ndarray:
        """The nominal command as the plant will execute it (e.g. steering clipped)."""
        return np.array(command, float)

    def hard_rows(self, x, u_nom) -> tuple[np.ndarray, np.ndarray]:
        """Hard input rows ``G u <= g`` (B, H, 2), (B, H) besides the box."""
        B = len(x)
        return np.zeros((B, 0, 2)), np.zeros((B, 0))

    def brake(self, x) -> np.ndarray:
        """The braking QP input (B, 2) (``x`` may be non-finite)."""
        return np.zeros((len(x), 2))

    def brake_command(self, x) -> np.ndarray:
        """The command (B, command_size) applied on bad input."""
        return np.zeros((len(x), self.command_size))


def _check_speed_range(v_min, v_max):
    if isinstance(v_min, bool) or not isinstance(v_min, numbers.Real):
        raise TypeError(f"v_min must be a real number; found {type(v_min).__name__}")
    check_positive("v_max", v_max, allow_zero=True)
    if not (np.isfinite(v_min) and v_min <= 0.0):
        raise ValueError(f"v_min must be finite and <= 0 (braking is v = 0); found {v_min}")


def _clip_steering(command, limit):
    """The commands (B, 2) with the steering angle (column 1) clipped at ±limit [rad]."""
    command = np.array(command, float)
    command[:, 1] = np.minimum(np.maximum(command[:, 1], -limit), limit)
    return command


def _look_ahead(x, lookahead):
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    p = np.empty((len(x), 2))
    p[:, 0] = x[:, 0] + lookahead * c
    p[:, 1] = x[:, 1] + lookahead * s
    J = np.empty((len(x), 2, 2))
    J[:, 0, 0], J[:, 0, 1] = c, -lookahead * s
    J[:, 1, 0], J[:, 1, 1] = s, lookahead * c
    return p, J, np.zeros((len(x), 2))


@dataclass(frozen=True)
class UnicycleCbf(CbfModel):
    r"""Differential drive, state/pose ``(x, y, θ)``, command ``(v [m/s], ω [rad/s])``.

    The barrier point is the look-ahead point :math:`p = (x + l\cos\theta,
    y + l\sin\theta)`, :math:`\dot p = \begin{bmatrix}\cos\theta & -l\sin\theta\\
    \sin\theta & l\cos\theta\end{bmatrix} u` (relative degree 1 in both inputs for
    l > 0). The margin is ``radius + lookahead``: a distance is 1-Lipschitz and the
    centre is ``l`` from p, so :math:`d(p) \ge r + l` keeps the disc of radius r clear.
    With l = 0 only v enters the rows (the filter can only slow down). Braking
    (v, ω) = (0, 0) keeps p still, so :math:`\dot h = 0` for static obstacles.

    Parameters: ``radius`` r, ``lookahead`` l [m]; limits ``v_min ≤ v ≤ v_max`` [m/s]
    (v_min ≤ 0 ≤ v_max), ``|ω| ≤ omega_max`` [rad/s].
    """

    radius: float = 0.1
    lookahead: float = 0.05
    v_min: float = -0.5
    v_max: float = 0.5
    omega_max: float = 2.0

    def __post_init__(self):
        check_positive("radius", self.radius, allow_zero=True)
        check_positive("lookahead", self.lookahead, allow_zero=True)
        _check_speed_range(self.v_min, self.v_max)
        check_positive("omega_max", self.omega_max, allow_zero=True)

    @property
    def margin(self):
        return self.radius + self.lookahead

    def bounds(self):
        return np.array([self.v_min, -self.omega_max]), np.array([self.v_max, self.omega_max])

    def kinematics(self, x):
        return _look_ahead(x, self.lookahead)


@dataclass(frozen=True)
class AckermannCbf(CbfModel):
    r"""Car (kinematic bicycle, :class:`~modelfirst.systems.plants.Ackermann`), state
    ``(x, y, θ)`` of the rear axle, command ``(v [m/s], φ [rad])``.

    The input is not affine in φ, but :math:`\dot\theta = v\tan\varphi / L = \omega`:
    the filter works in (v, ω) on the look-ahead point of :class:`UnicycleCbf`, with the
    steering limit as two hard rows :math:`|\omega| \le \sigma v \tan\varphi_{max} / L`,
    σ = sign of the nominal v (forward when v_nom ≥ 0) — the convex half of the set
    :math:`|\omega| \le |v|\tan\varphi_{max}/L`, which holds the brake (0, 0) — then maps
    back :math:`\varphi = \arctan(L\omega / v)` (the nominal steering, clipped, at v = 0):
    the car then moves exactly as the QP's (v, ω). The filter never reverses the
    direction of travel. The kinematic car's relative degree is 1 through the look-ahead
    point, so no high-order CBF is needed: this plant has no speed state (the car whose
    speed has inertia is :class:`AckermannHocbf`'s).

    Parameters: ``car`` (wheelbase L, steering_max φ_max), ``radius`` [m] of a disc
    holding the car around the rear axle centre, ``lookahead`` [m], ``v_min ≤ v ≤ v_max``.
    """

    car: Ackermann = field(default_factory=Ackermann)
    radius: float = 0.2
    lookahead: float = 0.1
    v_min: float = -0.5
    v_max: float = 0.5

    def __post_init__(self):
        if not isinstance(self.car, Ackermann) or self.car.has_speed_state:
            raise TypeError(f'car must be an Ackermann(input="speed"); found {self.car!r}')
        check_positive("radius", self.radius, allow_zero=True)
        check_positive("lookahead", self.lookahead, allow_zero=True)
        _check_speed_range(self.v_min, self.v_max)

    @property
    def margin(self):
        return self.radius + self.lookahead

    @property
    def _k(self):
        """tan φ_max / L [1/m]: |ω| ≤ k |v|."""
        return math.tan(self.car.steering_max) / self.car.wheelbase

    def bounds(self):
        w = self._k * max(-self.v_min, self.v_max)
        return np.array([self.v_min, -w]), np.array([self.v_max, w])

    def kinematics(self, x):
        return _look_ahead(x, self.lookahead)

    def admissible(self, command):
        return _clip_steering(command, self.car.steering_max)

    def qp_input(self, x, command):
        u = self.admissible(command)
        u[:, 1] = u[:, 0] * np.tan(u[:, 1]) / self.car.wheelbase
        return u

    def command(self, x, u, command):
        out = np.array(u, float)
        v, limit = out[:, 0], self.car.steering_max
        moving = v != 0.0
        ratio = np.divide(self.car.wheelbase * out[:, 1], v, out=np.zeros(len(v)), where=moving)
        phi = np.where(moving, np.arctan(ratio), command[:, 1])
        out[:, 1] = np.minimum(np.maximum(phi, -limit), limit)
        return out

    def hard_rows(self, x, u_nom):
        G = np.empty((len(x), 2, 2))
        G[:, 0, 0] = np.where(u_nom[:, 0] >= 0.0, -self._k, self._k)  # ±ω − σ k v ≤ 0
        G[:, 1, 0] = G[:, 0, 0]
        G[:, 0, 1], G[:, 1, 1] = 1.0, -1.0
        return G, np.zeros((len(x), 2))


@dataclass(frozen=True)
class AckermannHocbf(CbfModel):
    r"""Car with a speed state (``Ackermann(input="acceleration")``), state
    ``(x, y, θ, v)``, command ``(a [m/s²], φ [rad])``: a high-order CBF (``alpha1``,
    ``alpha`` of :class:`CbfConfig`, the rows of :class:`DoubleIntegratorCbf`).

    The barrier point is the rear-axle centre :math:`p = (x, y)`: :math:`\dot p = v e`,
    :math:`\ddot p = a\,e + v^2 \kappa\, n` with :math:`e = (\cos\theta,
    \sin\theta)`, :math:`n = (-\sin\theta, \cos\theta)` and the curvature
    :math:`\kappa = \tan\varphi / L`. That is affine in the QP inputs (a, κ), with no
    drift, so the relative degree is 2 in both (steering acts through v², and not at all
    at v = 0, where only braking is left). The box is :math:`|a| \le a_{max}`,
    :math:`|\kappa| \le \tan\varphi_{max} / L`; the command maps back exactly,
    φ = arctan(L κ). A point ahead of the axle would make :math:`\ddot p` depend on
    :math:`\dot\varphi`: a look-ahead is for the kinematic car (:class:`AckermannCbf`).

    Feasibility under bounded deceleration asks for a gentle α₁ (stopping from the
    closing speed α₁(h) takes α₁(h)² / 2a_max ≤ h), as for the double integrator;
    otherwise ``RELAXED`` and braking: a = −a_max sign(v), wheels straight. A sampled
    filter holding that for a period can carry v through 0 by at most a_max·period.
    Weigh κ lightly (``CbfConfig(weights=(1, 0.002))``: κ spans ±tan φ_max / L, about
    ±1.9 m⁻¹, and acts through v²): with equal weights the QP prefers braking, and a car
    driven at an obstacle stops in front of it (the CBF-QP deadlock) instead of steering
    round (``test_car_with_a_speed_state_hocbf_stays_clear_and_gets_past``).

    Parameters: ``car`` (an ``Ackermann(input="acceleration")``), ``radius`` [m] of a disc
    holding the car around the rear-axle centre, ``a_max`` [m/s²].
    """

    car: Ackermann = field(default_factory=lambda: Ackermann(input="acceleration"))
    radius: float = 0.2
    a_max: float = 1.0

    state_size = 4
    relative_degree = 2

    def __post_init__(self):
        if not (isinstance(self.car, Ackermann) and self.car.has_speed_state):
            raise TypeError(f'car must be an Ackermann(input="acceleration"); found {self.car!r}')
        check_positive("radius", self.radius, allow_zero=True)
        check_positive("a_max", self.a_max)

    @property
    def margin(self):
        return self.radius

    @property
    def _k(self):
        return math.tan(self.car.steering_max) / self.car.wheelbase

    def bounds(self):
        return np.array([-self.a_max, -self._k]), np.array([self.a_max, self._k])

    def kinematics(self, x):
        c, s, v = np.cos(x[:, 2]), np.sin(x[:, 2]), x[:, 3]
        J = np.empty((len(x), 2, 2))
        J[:, 0, 0], J[:, 0, 1] = c, -(v**2) * s
        J[:, 1, 0], J[:, 1, 1] = s, v**2 * c
        return np.ascontiguousarray(x[:, :2]), J, np.c_[v * c, v * s]

    def admissible(self, command):
        return _clip_steering(command, self.car.steering_max)

    def qp_input(self, x, command):
        u = self.admissible(command)
        u[:, 1] = np.tan(u[:, 1]) / self.car.wheelbase
        return u

    def command(self, x, u, command):
        out = np.array(u, float)
        out[:, 1] = np.arctan(self.car.wheelbase * out[:, 1])
        return self.admissible(out)

    def brake(self, x):
        v = np.where(np.isfinite(x[:, 3]), x[:, 3], 0.0)
        return np.c_[-self.a_max * np.sign(v), np.zeros(len(x))]

    def brake_command(self, x):
        return self.brake(x)


@dataclass(frozen=True)
class DoubleIntegratorCbf(CbfModel):
    r"""Planar double integrator, state ``(x, y, vx, vy)`` [m, m/s], command
    ``(ax, ay)`` [m/s²], ``|a_x|, |a_y| ≤ a_max``: relative degree 2, so the filter uses
    the high-order CBF (``alpha1``, ``alpha`` of :class:`CbfConfig`):

    .. math::

        \nabla d^\top u \ge -\kappa - \alpha_1'(h)\,\dot h - \alpha(\dot h + \alpha_1(h)),
        \qquad \dot h = \nabla d^\top (v - v_{obs}),\quad
        \kappa = v_{rel}^\top \nabla^2 d\, v_{rel}

    κ is exact for circles (:math:`(\|v_{rel}\|^2 - \dot h^2)/\rho`, ρ the distance to
    the centre) and taken as 0 for polygons, segments and the grid: outside an obstacle the
    distance is locally that to one edge or vertex, whose Hessian is positive
    semidefinite, so dropping it only tightens the row (the grid's bilinear field is an
    approximation of such a distance). Safety also needs :math:`\psi_1(0) \ge 0` (the robot
    does not start by closing in faster than :math:`\alpha_1(h)`), and with bounded
    accelerations the QP stays feasible only if :math:`\alpha_1` is gentle enough
    (stopping from the speed :math:`\alpha_1(h)` takes :math:`\alpha_1(h)^2 / 2a_{max}`,
    which must not exceed h: γ₁ ≤ √(2 a_max / h) for the distances that matter);
    otherwise the filter reports ``RELAXED`` and brakes along the velocity.

    Braking: the largest deceleration along the velocity that the box allows.
    """

    radius: float = 0.1
    a_max: float = 1.0

    state_size = 4
    relative_degree = 2

    def __post_init__(self):
        check_positive("radius", self.radius, allow_zero=True)
        check_positive("a_max", self.a_max)

    @property
    def margin(self):
        return self.radius

    def bounds(self):
        return np.full(2, -self.a_max), np.full(2, self.a_max)

    def kinematics(self, x):
        J = np.zeros((len(x), 2, 2))
        J[:, 0, 0] = J[:, 1, 1] = 1.0
        return np.ascontiguousarray(x[:, :2]), J, np.ascontiguousarray(x[:, 2:4])

    def brake(self, x):
        v = x[:, 2:4]
        v = np.where(np.isfinite(v).all(axis=1, keepdims=True), v, 0.0)
        top = np.abs(v).max(axis=1, keepdims=True)
        return np.divide(-self.a_max * v, top, out=np.zeros_like(v), where=top > 0.0)

    def brake_command(self, x):
        return self.brake(x)


# --- the filter as a library ---------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BarrierRows:
    """The barrier rows of a batch: ``a u >= b`` (B, K, 2), (B, K) in the QP inputs,
    barriers ``h`` (B, K) [m] (+inf for an empty moving slot) and ``present`` (B, K)."""

    a: np.ndarray
    b: np.ndarray
    h: np.ndarray
    present: np.ndarray


@dataclass(frozen=True, eq=False)
class CbfResult:
    """Filter output for a batch (leading axis B) or one state (no leading axis):
    ``safe_command``, ``status`` (:class:`CbfStatus` values), ``min_barrier`` [m] (min
    of h over the barriers present; +inf with none, NaN on invalid input), ``active``
    (K bools), ``slack`` (≥ 0, in the rows' units: m/s, or m/s² for relative degree 2)."""

    safe_command: np.ndarray
    status: np.ndarray
    min_barrier: np.ndarray
    active: np.ndarray
    slack: np.ndarray


class CbfFilter:
    r"""The CBF safety filter of a :class:`CbfModel` as a library (no Drake), vectorised
    over a batch of states.

    Barriers, one per obstacle in this order: the static ``obstacles`` (circles, polygons,
    segments: :func:`~modelfirst.systems.safety.geometry.signed_distances`), the ``grid``
    (:class:`~modelfirst.systems.safety.geometry.GridDistance`: one barrier, with
    ``resolution/√2`` more margin for the field's interpolation error), then ``max_moving``
    moving circles (rows ``(x, y, r, vx, vy)``; :math:`\partial_t h = -\nabla d\cdot
    v_{obs}`). Each is :math:`h = d - \mu`, μ = model margin + ``config.margin``.

    With gains for α (and α₁) the rows are built in compiled code fused with the solve
    (circles, polygons and segments from :meth:`Obstacles.packed`, with the conventions of
    ``signed_distances``; the grid through :class:`GridDistance`); with callables, by
    :meth:`rows` (numpy, ``signed_distances``) — the same rows (a test checks both).

    No barrier is pruned: a far obstacle's row cannot bind (for relative degree 1 it
    holds for every input of the box once :math:`\alpha(h) \ge \max_{u}\|J u\| +
    \|v_{obs}\|`), and the kernel discards it in one comparison.

    Example
    -------
    >>> from modelfirst.systems.safety.geometry import Obstacles
    >>> cbf = CbfFilter(UnicycleCbf(), obstacles=Obstacles(circles=[(1.0, 0.0, 0.3)]))
    >>> out = cbf.filter([0.0, 0.0, 0.0], [0.8, 0.0])  # h = 0.5 m: v ≤ γ h = 0.5 m/s
    >>> CbfStatus(out.status).name, out.safe_command.round(12).tolist()
    ('ACTIVE', [0.5, 0.0])
    """

    def __init__(
        self,
        model: CbfModel,
        *,
        obstacles: Obstacles | None = None,
        grid: GridDistance | None = None,
        max_moving: int = 0,
        config: CbfConfig | None = None,
    ):
        if not isinstance(model, CbfModel):
            raise TypeError(f"model must be a CbfModel; found {type(model).__name__}")
        if obstacles is not None and not isinstance(obstacles, Obstacles):
            raise TypeError(f"obstacles must be an Obstacles; found {type(obstacles).__name__}")
        if grid is not None and not isinstance(grid, GridDistance):
            raise TypeError(f"grid must be a GridDistance; found {type(grid).__name__}")
        if isinstance(max_moving, bool) or not isinstance(max_moving, numbers.Integral):
            raise TypeError(f"max_moving must be an int; found {type(max_moving).__name__}")
        if max_moving < 0:
            raise ValueError(f"max_moving must be >= 0; found {max_moving}")
        config = CbfConfig() if config is None else config
        if not isinstance(config, CbfConfig):
            raise TypeError(f"config must be a CbfConfig; found {type(config).__name__}")
        self.model, self.config, self.grid = model, config, grid
        self.obstacles = obstacles if obstacles is not None else Obstacles()
        self.max_moving = int(max_moving)
        self.circles, edges, offsets, segments = (
            np.ascontiguousarray(v) for v in self.obstacles.packed()
        )
        self._packed = (edges.reshape(-1, 2, 2), offsets.astype(np.int64), segments)
        others = Obstacles(polygons=self.obstacles.polygons, segments=self.obstacles.segments)
        self._others = others if others.count else None  # polygons and segments
        self.num_static = self.obstacles.count
        self.num_barriers = self.num_static + (grid is not None) + self.max_moving
        lower, upper = model.bounds()
        self.lower, self.upper = np.array(lower, float), np.array(upper, float)
        if self.lower.shape != (2,) or self.upper.shape != (2,):
            raise ValueError("the model's input box must hold 2 lower and 2 upper bounds")
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            raise ValueError("the model's input box must be finite")
        margin = model.margin + config.margin
        self.margins = np.full(self.num_barriers, margin)
        if grid is not None:
            self.margins[self.num_static] += grid.resolution / np.sqrt(2.0)
        nc, K = len(self.circles), self.num_barriers
        self._circle = np.zeros(K, bool)  # columns whose HOCBF curvature κ is a circle's
        self._circle[:nc] = True
        self._circle[K - self.max_moving :] = True
        self._W, self._Winv = config._W, np.linalg.inv(config._W)
        self._fused = config._alpha.gain is not None and (
            model.relative_degree == 1 or config._alpha1.gain is not None
        )

    # -- rows -------------------------------------------------------------------------

    def _extra(self, p, polygons=True):
        """Signed distances and gradients of the polygons and segments (with
        ``polygons``) and of the grid (B, Ke)."""
        columns, gradients = [], []
        if polygons and self._others is not None:
            d, grad = signed_distances(p, self._others)
            columns.append(d)
            gradients.append(grad)
        if self.grid is not None:
            d, grad = self.grid(p)
            columns.append(d[:, None])
            gradients.append(grad[:, None, :])
        if not columns:
            return np.zeros((len(p), 0)), np.zeros((len(p), 0, 2))
        if len(columns) == 1:
            return np.ascontiguousarray(columns[0]), np.ascontiguousarray(gradients[0])
        return np.concatenate(columns, axis=1), np.concatenate(gradients, axis=1)

    def _moving(self, obstacles, B):
        size = self.max_moving * MOVING_SIZE
        if size == 0:
            return np.zeros((B, 0))
        if obstacles is None:
            return np.zeros((B, size))
        moving = np.asarray(obstacles, float)
        if moving.shape[-1] != size:
            raise ValueError(f"obstacles must have {size} values per state; found {moving.shape}")
        moving = moving.reshape(-1, size)
        return moving if len(moving) == B else np.broadcast_to(moving, (B, size))

    def rows(self, states, obstacles=None) -> BarrierRows:
        r"""The barrier rows :math:`a u \ge b` of a batch of finite states (B, n), with
        ``obstacles`` (B, k·5) or (k·5,) the moving rows (numpy; any class-K α)."""
        x = np.asarray(states, float).reshape(-1, self.model.state_size)
        B, K, nc = len(x), self.num_barriers, len(self.circles)
        moving = self._moving(obstacles, B).reshape(B, self.max_moving, MOVING_SIZE)
        p, J, p_dot = self.model.kinematics(x)
        centres = np.concatenate(
            [np.broadcast_to(self.circles[:, :2], (B, nc, 2)), moving[..., :2]], axis=1
        )
        offset = p[:, None, :] - centres
        rho_c = np.sqrt(offset[..., 0] ** 2 + offset[..., 1] ** 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = np.where(rho_c[..., None] > 0.0, offset / rho_c[..., None], [1.0, 0.0])
        radii_c = np.concatenate([np.broadcast_to(self.circles[:, 2], (B, nc)), moving[..., 2]], 1)
        extra_d, extra_g = self._extra(p)
        first = K - self.max_moving
        d = np.concatenate(
            [rho_c[:, :nc] - radii_c[:, :nc], extra_d, rho_c[:, nc:] - radii_c[:, nc:]], 1
        )
        grad = np.concatenate([unit[:, :nc], extra_g, unit[:, nc:]], axis=1)
        rho = np.concatenate([rho_c[:, :nc], np.zeros_like(extra_d), rho_c[:, nc:]], axis=1)
        v_obs = np.zeros((B, K, 2))
        v_obs[:, first:] = moving[..., 3:5]
        present = np.ones((B, K), bool)
        present[:, first:] = moving[..., 2] > 0.0
        h = d - self.margins
        a = np.einsum("bkj,bji->bki", grad, J)
        alpha = self.config._alpha
        with np.errstate(invalid="ignore", over="ignore"):
            if self.model.relative_degree == 1:
                b = -alpha(h) + np.einsum("bki,bki->bk", grad, v_obs)
            else:
                v_rel = p_dot[:, None, :] - v_obs
                h_dot = np.einsum("bki,bki->bk", grad, v_rel)
                curved = self._circle & (rho > 0.0)
                kappa = np.where(
                    curved,
                    (np.einsum("bki,bki->bk", v_rel, v_rel) - h_dot**2) / np.where(curved, rho, 1),
                    0.0,
                )
                alpha1 = self.config._alpha1
                b = -kappa - alpha1.slope(h) * h_dot - alpha(h_dot + alpha1(h))
        b = np.where(np.isnan(b) | (b > _BIG), _BIG, b)  # h = -inf: a row that cannot hold
        b = np.where(present, b, -np.inf)
        return BarrierRows(a, b, np.where(present, h, np.inf), present)

    # -- solving ----------------------------------------------------------------------

    def filter_batch(self, states, commands, obstacles=None) -> CbfResult:
        """The filter on a batch: ``states`` (B, n), ``commands`` (B, m), ``obstacles``
        (B, k·5) or (k·5,) or None (every moving slot empty). Rows with a non-finite
        state, command or obstacle value get the braking command and INVALID_INPUT.
        :meth:`filter` is this with B = 1 (the same kernel: bitwise equal)."""
        model = self.model
        x = np.asarray(states, float).reshape(-1, model.state_size)
        u_in = np.asarray(commands, float).reshape(-1, model.command_size)
        if len(u_in) != len(x):
            raise ValueError(f"{len(x)} states but {len(u_in)} commands")
        B, K = len(x), self.num_barriers
        moving = self._moving(obstacles, B)
        all_valid = bool(np.isfinite(x).all() and np.isfinite(u_in).all())
        if self.max_moving:
            all_valid = all_valid and bool(np.isfinite(moving).all())
        if all_valid:
            xs, us = x, u_in
        else:
            valid = np.isfinite(x).all(axis=1) & np.isfinite(u_in).all(axis=1)
            valid &= np.isfinite(moving).all(axis=1)
            xs, us = np.where(valid[:, None], x, 0.0), np.where(valid[:, None], u_in, 0.0)
            moving = np.where(valid[:, None], moving, 0.0)
        u_nom = model.qp_input(xs, us)
        G, g = model.hard_rows(xs, u_nom)
        target = model.brake(xs)
        u, slack, code = np.empty((B, 2)), np.empty(B), np.empty(B, np.int64)
        active = np.empty((B, K), np.bool_)
        # The hard rows, the box, the metric, the targets and the outputs: both kernels'.
        solve = (
            np.ascontiguousarray(G), np.ascontiguousarray(g), self.lower, self.upper,
            self._W, self._Winv, np.ascontiguousarray(u_nom), np.ascontiguousarray(target),
            u, slack, code, active,
        )  # fmt: skip
        if self._fused:
            p, J, p_dot = model.kinematics(xs)
            extra_d, extra_g = self._extra(p, polygons=False)
            h = np.empty((B, K))
            _filter_kernel(
                p,
                J,
                p_dot,
                model.relative_degree == 2,
                self.circles,
                *self._packed,
                extra_d,
                extra_g,
                np.ascontiguousarray(moving).reshape(B, self.max_moving, MOVING_SIZE),
                self.margins,
                float(self.config._alpha.gain),
                float(self.config._alpha1.gain or 0.0),
                *solve,
                h,
            )
        else:
            rows = self.rows(xs, moving)
            h = rows.h
            _solve_rows_batch(
                np.ascontiguousarray(rows.a),
                np.ascontiguousarray(rows.b),
                *solve,
            )
        admissible = model.admissible(us)
        passed = code == _PASS
        command = np.where(passed[:, None], admissible, model.command(xs, u, us))
        unchanged = passed & (admissible == us).all(axis=1)
        status = np.where(unchanged, _PASS, np.maximum(code, _ACTIVE))
        min_barrier = h.min(axis=1) if K else np.full(B, np.inf)
        if not all_valid:
            bad = ~valid
            command[bad] = model.brake_command(x[bad])
            status[bad] = CbfStatus.INVALID_INPUT
            min_barrier[bad] = np.nan
            active[bad] = False
            slack[bad] = 0.0
        return CbfResult(command, status, min_barrier, active, slack)

    def filter(self, state, command, obstacles=None) -> CbfResult:
        """The filter for one state (n,) and command (m,): a :class:`CbfResult` without
        the batch axis (``status`` an int)."""
        r = self.filter_batch(
            np.asarray(state, float)[None], np.asarray(command, float)[None], obstacles
        )
        return CbfResult(
            r.safe_command[0],
            int(r.status[0]),
            float(r.min_barrier[0]),
            r.active[0],
            float(r.slack[0]),
        )

    def qp_data(self, state, command, obstacles=None):
        r"""The QP of one (finite) state in OSQP's form, for other solvers:
        :math:`\min \tfrac12 u^\top P u + q^\top u` s.t. :math:`l \le A u \le u_b`, rows
        = present barrier rows, the model's hard rows, the box (identity). Returns
        ``(P, q, A, l, u_b)`` dense; when the QP is feasible its optimum is the QP input
        of :meth:`filter` (for :class:`AckermannCbf`: (v, ω), not (v, φ))."""
        x = np.asarray(state, float).reshape(1, self.model.state_size)
        rows = self.rows(x, obstacles)
        u_nom = self.model.qp_input(x, np.asarray(command, float).reshape(1, -1))
        G, g = self.model.hard_rows(x, u_nom)
        keep = rows.b[0] != -np.inf
        W = self._W
        A = np.vstack([rows.a[0][keep], G[0], np.eye(2)])
        lower = np.concatenate([rows.b[0][keep], np.full(len(g[0]), -np.inf), self.lower])
        upper = np.concatenate([np.full(keep.sum(), np.inf), g[0], self.upper])
        return 2.0 * W, -2.0 * W @ u_nom[0], A, lower, upper


# --- the Drake block -----------------------------------------------------------------------


class SafetyFilter(LeafSystem):
    r"""CBF safety filter between a controller and a plant with the same command.

    .. pydrake_system::

        name: SafetyFilter
        input_ports:
        - state
        - command
        - obstacles (only with max_moving > 0)
        output_ports:
        - safe_command
        - status
        - min_barrier
        - active
        - slack

    Ports: ``state`` (the model's state: pose (x [m], y [m], θ [rad]) of a mobile base,
    (x, y, vx, vy) of the double integrator), ``command`` (the nominal command, (v [m/s],
    ω [rad/s]), (v [m/s], φ [rad]) or (ax, ay) [m/s²]), ``obstacles`` (``max_moving`` rows
    ``(x, y, r, vx, vy)`` [m, m, m, m/s, m/s], world frame; r ≤ 0 an empty slot; required
    when declared: unconnected counts as bad input), ``safe_command`` (same layout as
    ``command``), ``status`` (a :class:`CbfStatus`), ``min_barrier`` (min h [m] over
    the barriers present), ``active`` (one 0/1 per barrier: binding at the solution, in
    the order of :class:`CbfFilter`), ``slack`` (≥ 0, in the rows' units).

    The law (:mod:`module docstring <modelfirst.systems.safety.cbf>`):

    .. math::

        u^\star = \arg\min_u (u - u_{nom})^\top W (u - u_{nom})\ \text{s.t.}\
        \nabla h_i^\top \dot p(u) + \partial_t h_i + \alpha(h_i) \ge 0,\
        u_{min} \le u \le u_{max}

    ``period=None``: direct feedthrough, the QP solved whenever an output is evaluated
    (once per context change, cached): the continuous-time guarantee
    :math:`h(t) \ge h(0) e^{-\gamma t} \ge 0`. ``period=p`` [s]: sampled and held (the
    outputs are discrete state, updated every p). The CBF condition then holds at the
    sample instants only: over one hold the distance (1-Lipschitz) can fall below its
    value at the sample by at most :math:`p\,(\max\|\dot p\| + \max\|v_{obs}\|)`
    (0.009 m for a unicycle at 0.5 m/s, 2 rad/s, l = 0.15 m, p = 1/64 s), in practice
    O(p²) since the held command keeps :math:`\dot h \ge -\alpha(h)` at the sample. Add
    that to ``config.margin``; it bounds the excursion, it is not a proof of invariance
    of the sampled loop (that needs a sampled-data CBF, e.g. a margin on α).

    On non-finite input the output is the model's braking command with INVALID_INPUT
    (also the held output of a sampled filter before its first sample). When barriers and
    limits cannot all hold: RELAXED, the minimal common slack on the barrier rows and, of
    the inputs reaching it, the one closest to braking; the next evaluation starts afresh
    from the new state.

    Parameters
    ----------
    model : CbfModel
        :class:`UnicycleCbf`, :class:`AckermannCbf`, :class:`DoubleIntegratorCbf`...
    obstacles : Obstacles, optional
        Static circles, polygons and segments (world frame, m).
    grid : GridDistance, optional
        An occupancy grid's signed distance field (one barrier).
    max_moving : int
        Number of moving-obstacle slots on the ``obstacles`` port.
    config : CbfConfig
    period : float, optional
        Sample period [s] (e.g. 1/64) or None (continuous).

    Example
    -------
    >>> from pydrake.systems.framework import DiagramBuilder
    >>> from modelfirst.systems.plants import Plant, Unicycle
    >>> builder = DiagramBuilder()
    >>> robot = builder.AddSystem(Plant(Unicycle()))
    >>> shield = builder.AddSystem(SafetyFilter(
    ...     UnicycleCbf(radius=0.1), obstacles=Obstacles(circles=[(1.0, 0.0, 0.2)])))
    >>> builder.Connect(robot.GetOutputPort("pose"), shield.GetInputPort("state"))
    >>> builder.Connect(shield.GetOutputPort("safe_command"), robot.GetInputPort("command"))
    """

    def __init__(
        self,
        model: CbfModel,
        *,
        obstacles: Obstacles | None = None,
        grid: GridDistance | None = None,
        max_moving: int = 0,
        config: CbfConfig | None = None,
        period: float | None = None,
    ):
        super().__init__()
        self.core = CbfFilter(
            model, obstacles=obstacles, grid=grid, max_moving=max_moving, config=config
        )
        self.period = None if period is None else check_positive("period", period)
        m, K = model.command_size, self.core.num_barriers
        self._sizes = (m, 1, 1, K, 1)
        self._state = self.DeclareVectorInputPort("state", model.state_size)
        self._command = self.DeclareVectorInputPort("command", m)
        self._obstacles = (
            self.DeclareVectorInputPort("obstacles", max_moving * MOVING_SIZE)
            if max_moving
            else None
        )
        size = sum(self._sizes)
        if self.period is None:
            self._solution = self.DeclareCacheEntry(
                "cbf solution",
                ValueProducer(
                    allocate=AbstractValue.Make(np.zeros(size)).Clone, calc=self._calc_cache
                ),
                {self.all_input_ports_ticket()},
            )
            ticket = self._solution.ticket()

            def read(context):
                return self._solution.Eval(context)

        else:
            initial = self._pack_initial()
            self._held = self.DeclareDiscreteState(BasicVector(initial))
            self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
            ticket = self.discrete_state_ticket(self._held)

            def read(context):
                return context.get_discrete_state(self._held).get_value()

        start = 0
        for name, n in zip(
            ("safe_command", "status", "min_barrier", "active", "slack"), self._sizes, strict=True
        ):
            self.DeclareVectorOutputPort(
                name,
                n,
                lambda c, out, a=start, z=start + n: out.SetFromVector(read(c)[a:z]),
                prerequisites_of_calc={ticket},
            )
            start += n

    def _pack_initial(self):
        """Before the first sample: braking, INVALID_INPUT (no input read yet)."""
        model, K = self.core.model, self.core.num_barriers
        brake = model.brake_command(np.zeros((1, model.state_size)))[0]
        return np.concatenate([brake, [float(CbfStatus.INVALID_INPUT), np.nan], np.zeros(K), [0.0]])

    def _solve(self, context) -> np.ndarray:
        x = self._state.Eval(context)
        u = self._command.Eval(context)
        moving = None
        if self._obstacles is not None:
            if self._obstacles.HasValue(context):
                moving = self._obstacles.Eval(context)
            else:
                moving = np.full(self._obstacles.size(), np.nan)  # unconnected: bad input
        r = self.core.filter_batch(x[None], u[None], moving)
        return np.concatenate(
            [r.safe_command[0], [float(r.status[0]), r.min_barrier[0]], r.active[0], r.slack]
        )

    def _calc_cache(self, context, value):
        value.set_value(self._solve(context))

    def _update(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._held).SetFromVector(self._solve(context))

    def filter_batch(self, states, commands, obstacles=None) -> CbfResult:
        """:meth:`CbfFilter.filter_batch` of this block's filter (Monte Carlo)."""
        return self.core.filter_batch(states, commands, obstacles)

    def qp_data(self, state, command, obstacles=None):
        """:meth:`CbfFilter.qp_data` of this block's filter (benchmarks)."""
        return self.core.qp_data(state, command, obstacles)
