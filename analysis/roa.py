r"""Regions of attraction of a saturated state-feedback loop: certified by sums of squares
(SOS) on the loop's Taylor polynomial, and sampled on the true nonlinear loop.

**Certified.** In deviation coordinates :math:`\delta x = x - x_{op}` the loop
:math:`\dot x = f(x, \mathrm{sat}(u_{op} - K\delta x))` (a
:class:`~modelfirst.systems.batch.StateFeedbackLaw`) is split into the pieces where
each input is below, within or above its limits; on each piece the dynamics are a
polynomial :math:`f_i(\delta x)` (Taylor to ``taylor_degree``) and the piece is
:math:`\{g_{ij}(\delta x) \ge 0\}` (linear). The set :math:`\Omega_\rho = \{V \le \rho\}`
of :math:`V = \delta x^\top P \delta x` is a region of attraction of that polynomial model
when, for every piece,

.. math::

    -\dot V_i - \varepsilon\|\delta x\|^2 - \lambda_i(\rho - V)
    - \textstyle\sum_j \sigma_{ij} g_{ij}\ \text{is SOS},\qquad
    \lambda_i, \sigma_{ij}\ \text{SOS}

(the S-procedure: :math:`\dot V < 0` wherever :math:`V \le \rho` on the piece; the
saturated pieces are handled exactly, not by staying where no input saturates). The
largest ρ is found by bisection (one SDP per step, Clarabel). Starting from the LQR's
:math:`P` (or the Lyapunov equation's), the search then alternates as in Tedrake's
*Underactuated Robotics* (§ 9, "alternations"): fix V at ``backoff``·ρ_max and find the
multipliers; fix them and find the P whose level set reaches furthest along every axis
(minimise the largest :math:`V(e_i r_i)` at the current half-widths :math:`r_i`); re-find
ρ; until the half-widths grow by less than ``tol``.

The certificate holds for the polynomial model, not the true dynamics: :func:`validate`
simulates the true nonlinear loop from seeded samples inside :math:`\Omega_\rho` and counts
those that do not converge (a failure is reported, never hidden).

**Sampled.** :func:`sampled_fraction` (seeded samples in a box, converged fraction with a
Wilson interval), :func:`ray_halfwidths` (the basin's boundary by bisection along rays)
and :func:`basin_slice` (a 2-D slice as an image) take a ``converged(states) -> bools``
callable, so any simulator (a batch of closed loops) can answer.

References: P. Parrilo, "Structured semidefinite programs and semialgebraic geometry
methods in robustness and optimization", 2000; R. Tedrake, *Underactuated Robotics*, ch. 9
(Lyapunov analysis, regions of attraction, alternations); Drake's
``RegionOfAttraction`` (a fixed V, no saturation). Course notes L21, challenge ★★ (1).
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from pydrake.symbolic import (
    Expression,
    Jacobian,
    MakeVectorVariable,
    Polynomial,
    TaylorExpand,
    Variables,
)

from modelfirst.analysis.montecarlo import concatenate_chunks, run_chunks
from modelfirst.systems.batch import StateFeedbackLaw, simulate_batch
from modelfirst.systems.validation import as_matrix, check_positive

__all__ = [
    "PolynomialLoop",
    "RoaSpec",
    "SosCertificate",
    "basin_report",
    "basin_slice",
    "certified_roa",
    "polynomial_loop",
    "ray_halfwidths",
    "sampled_fraction",
    "sos_level",
    "validate",
    "wilson_interval",
]

_SMALL = 1e-12  # Taylor coefficients below this are round-off (sin π, cos π/2)


@dataclass(frozen=True, eq=False)
class PolynomialLoop:
    """A closed loop as polynomial pieces in deviation coordinates ``x`` (symbolic
    variables): ``pieces`` = tuple of (f (n,) polynomial Expressions, g tuple of linear
    Expressions ≥ 0 on the piece, label); ``A`` the linearisation at 0 (n, n)."""

    x: np.ndarray
    pieces: tuple
    A: np.ndarray


def polynomial_loop(model, law: StateFeedbackLaw, taylor_degree: int = 3) -> PolynomialLoop:
    r"""The loop ``model`` (a :class:`~modelfirst.systems.plants.PlantModel`, continuous)
    under ``law`` (its continuous form: a ``period`` is ignored) as
    :class:`PolynomialLoop` pieces: for each input, the regimes below / within / above its
    limits (one regime when it has none), the dynamics Taylor expanded to
    ``taylor_degree`` about :math:`\delta x = 0` in every piece."""
    if getattr(model, "period", None) is not None:
        raise ValueError("polynomial_loop needs a continuous-time model; found a discrete one")
    if not isinstance(law, StateFeedbackLaw):
        raise TypeError(f"law must be a StateFeedbackLaw; found {type(law).__name__}")
    if not np.all((law.u_min < law.u_op) & (law.u_op < law.u_max)):
        raise ValueError(
            f"the operating input must be strictly inside the limits: u_min {law.u_min}, "
            f"u_op {law.u_op}, u_max {law.u_max}"
        )
    if isinstance(taylor_degree, bool) or not isinstance(taylor_degree, int) or taylor_degree < 1:
        raise ValueError(f"taylor_degree must be an int >= 1; found {taylor_degree!r}")
    n, m = law.K.shape[1], law.K.shape[0]
    if model.num_states != n or model.num_inputs != m:
        raise ValueError(
            f"the law is for {n} states and {m} inputs; the model has {model.num_states} "
            f"and {model.num_inputs}"
        )
    x = MakeVectorVariable(n, "dx")
    at_zero = {v: 0.0 for v in x}
    with np.errstate(invalid="ignore"):  # numpy's flags on object arrays mean nothing here
        linear = law.u_op - law.K @ x
    regimes = []
    for j in range(m):
        options = [("within", linear[j], [])]
        if np.isfinite(law.u_max[j]):
            options[0][2].append(law.u_max[j] - linear[j])
            options.append((f"u{j} at max", Expression(law.u_max[j]), [linear[j] - law.u_max[j]]))
        if np.isfinite(law.u_min[j]):
            options[0][2].append(linear[j] - law.u_min[j])
            options.append((f"u{j} at min", Expression(law.u_min[j]), [law.u_min[j] - linear[j]]))
        regimes.append(options)
    pieces = []
    with np.errstate(invalid="ignore"):  # numpy's flags on object arrays mean nothing here
        for combo in itertools.product(*regimes):
            u = np.array([value for _, value, _ in combo])
            f = model.dynamics(law.x_op + x, u)
            polynomial = [
                Polynomial(TaylorExpand(fi, at_zero, taylor_degree), Variables(x))
                .RemoveTermsWithSmallCoefficients(_SMALL)
                .ToExpression()
                for fi in f
            ]
            label = ", ".join(name for name, _, _ in combo)
            pieces.append((np.array(polynomial), tuple(g for _, _, gs in combo for g in gs), label))
    within = pieces[0][0]
    A = np.array([[e.Evaluate(at_zero) for e in row] for row in Jacobian(within, x)])
    return PolynomialLoop(x, tuple(pieces), A)


def _quiet_solve(prog):
    """Solve with Clarabel, Drake's INFO lines on numerical trouble silenced (a failed
    solve is an answer here: not certified)."""
    logger = logging.getLogger("drake")
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        return ClarabelSolver().Solve(prog)
    finally:
        logger.setLevel(level)


def _form(x, P):
    """xᵀPx of symbolic x (P floats or decision variables)."""
    with np.errstate(invalid="ignore"):  # numpy's flags on object arrays mean nothing here
        return x @ P @ x


def _program(loop: PolynomialLoop) -> MathematicalProgram:
    prog = MathematicalProgram()
    prog.AddIndeterminates(loop.x)
    return prog


def _add_conditions(prog, loop: PolynomialLoop, V, level, eps, multipliers=None) -> list:
    """Add the SOS conditions of the level ``level`` of V (an Expression, possibly in
    decision variables of ``prog``) on every piece, with new SOS multipliers (λ and σ of
    degree 2) or the given ``multipliers`` [(λ, [σ, ...]) Expressions per piece]. Returns
    the new multipliers' polynomials."""
    x = loop.x
    xx = _form(x, np.eye(len(x)))
    found = []
    for k, (f, g, _) in enumerate(loop.pieces):
        Vdot = sum(V.Differentiate(x[i]) * f[i] for i in range(len(x)))
        if multipliers is None:
            lam = prog.NewSosPolynomial(Variables(x), 2)[0]
            sigmas = [prog.NewSosPolynomial(Variables(x), 2)[0] for _ in g]
            found.append((lam, sigmas))
            lam_e, sigma_e = lam.ToExpression(), [s.ToExpression() for s in sigmas]
        else:
            lam_e, sigma_e = multipliers[k]
        expr = -Vdot - eps * xx - lam_e * (level - V)
        for sigma, gi in zip(sigma_e, g, strict=True):
            expr = expr - sigma * gi
        prog.AddSosConstraint(expr)
    return found


def _certifies(loop, P, level, eps) -> bool:
    prog = _program(loop)
    _add_conditions(prog, loop, _form(loop.x, P), level, eps)
    return _quiet_solve(prog).is_success()


def sos_level(loop: PolynomialLoop, P, *, eps: float = 1e-4, rel_tol: float = 1e-2, start=1.0):
    """The largest level ρ [V's units] (relative tolerance ``rel_tol``) for which the SOS
    conditions certify :math:`\\{\\delta x^\\top P \\delta x \\le \\rho\\}`, and the number
    of SDPs solved; 0 when none is certified (not even a small one)."""
    P = as_matrix("P", P, (len(loop.x), len(loop.x)))
    lo, hi, solves = 0.0, float(start), 0
    while True:  # bracket: grow until it fails
        solves += 1
        if not _certifies(loop, P, hi, eps):
            break
        lo, hi = hi, 2.0 * hi
        if hi > 1e12:
            return math.inf, solves  # the whole space (a globally stable model)
    if lo == 0.0:  # shrink until one holds
        while hi > 1e-9 * start:
            hi *= 0.25
            solves += 1
            if _certifies(loop, P, hi, eps):
                lo, hi = hi, 4.0 * hi
                break
        else:
            return 0.0, solves
    while hi - lo > rel_tol * lo:
        mid = 0.5 * (lo + hi)
        solves += 1
        if _certifies(loop, P, mid, eps):
            lo = mid
        else:
            hi = mid
    return lo, solves


def _half_widths(P, level) -> np.ndarray:
    return np.sqrt(level / np.diag(P))


def _grow(loop, P, level, eps):
    """One alternation: multipliers at ``level`` for V = δxᵀPδx, then the P' with
    {δxᵀP'δx ≤ 1} certified by them reaching furthest along every axis (None if an SDP
    fails)."""
    x, n = loop.x, len(loop.x)
    prog = _program(loop)
    found = _add_conditions(prog, loop, _form(x, P), level, eps)
    result = _quiet_solve(prog)
    if not result.is_success():
        return None
    # Divided by ℓ = level, the conditions on V hold for V/ℓ at the level 1 with the same
    # λ, σ/ℓ and ε/ℓ: the new P starts from P/ℓ, feasible.
    multipliers = [
        (
            result.GetSolution(lam).ToExpression(),
            [result.GetSolution(s).ToExpression() / level for s in sigmas],
        )
        for lam, sigmas in found
    ]
    reach = _half_widths(P, level)
    prog = _program(loop)
    Pn = prog.NewSymmetricContinuousVariables(n, "P")
    with np.errstate(invalid="ignore"):
        prog.AddPositiveSemidefiniteConstraint(Pn - 1e-9 * np.eye(n))
    t = prog.NewContinuousVariables(1, "t")[0]
    for i in range(n):  # minimise the largest V(r_i e_i): every half-width grows
        prog.AddLinearConstraint(Pn[i, i] * reach[i] ** 2 <= t)
    prog.AddLinearCost(t)
    _add_conditions(prog, loop, _form(x, Pn), 1.0, eps / level, multipliers)
    result = _quiet_solve(prog)
    return result.GetSolution(Pn) if result.is_success() else None


@dataclass(frozen=True, eq=False)
class SosCertificate:
    r"""A certified region of attraction :math:`\{x : (x - x_{op})^\top P (x - x_{op}) \le
    \rho\}` of the loop's Taylor polynomial model.

    ``level`` ρ, ``lyapunov_matrix`` P (n, n), ``x_op`` (n,), ``half_widths`` (n,) [the
    states' units] of the set along each axis, ``initial_half_widths`` those of the
    starting candidate (LQR or Lyapunov equation) before the alternations,
    ``iterations`` alternations done, ``solves`` SDPs, ``sos_time_s`` [s], ``history``
    the half-widths after each alternation, ``taylor_degree``.
    """

    level: float
    lyapunov_matrix: np.ndarray
    x_op: np.ndarray
    half_widths: np.ndarray
    initial_half_widths: np.ndarray
    iterations: int
    solves: int
    sos_time_s: float
    taylor_degree: int
    history: tuple = field(default=())

    def value(self, states) -> np.ndarray:
        """V(x) = (x − x_op)ᵀ P (x − x_op) for states (B, n) -> (B,)."""
        d = np.asarray(states, float) - self.x_op
        return np.einsum("bi,ij,bj->b", d, self.lyapunov_matrix, d)

    def contains(self, states) -> np.ndarray:
        """(B,) bool: V(x) ≤ ρ."""
        return self.value(states) <= self.level

    def sample(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` states drawn uniformly in the set (B, n)."""
        n = len(self.x_op)
        direction = rng.normal(size=(count, n))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        radius = rng.uniform(size=(count, 1)) ** (1.0 / n)
        L = np.linalg.cholesky(self.lyapunov_matrix / self.level)  # P/ρ = L Lᵀ
        return self.x_op + scipy.linalg.solve_triangular(L.T, (radius * direction).T).T


def _initial_matrix(loop: PolynomialLoop, lyapunov) -> np.ndarray:
    n = len(loop.x)
    if lyapunov is None:  # AᵀP + PA = −I
        return scipy.linalg.solve_continuous_lyapunov(loop.A.T, -np.eye(n))
    P = as_matrix("lyapunov", lyapunov, (n, n))
    P = 0.5 * (P + P.T)
    if np.linalg.eigvalsh(P).min() <= 0:
        raise ValueError("lyapunov must be symmetric positive definite")
    decay = np.linalg.eigvalsh(P @ loop.A + loop.A.T @ P).max()
    if decay >= 0:
        raise ValueError(
            "lyapunov is not a Lyapunov function of the linearised loop (PA + AᵀP has the "
            f"eigenvalue {decay:.4g} >= 0): no level set of it can be certified"
        )
    return P


def certified_roa(
    model,
    law: StateFeedbackLaw,
    *,
    lyapunov=None,
    taylor_degree: int = 3,
    iterations: int = 30,
    tol: float = 0.01,
    backoff: float = 0.9,
    eps: float = 1e-4,
    progress: Callable[[float, str], None] | None = None,
) -> SosCertificate:
    r"""The certified region of attraction of ``model`` under ``law``
    (:class:`SosCertificate`; module docstring for the conditions).

    ``lyapunov`` P₀ (n, n) of the first candidate :math:`\delta x^\top P_0 \delta x` (the
    LQR's Riccati solution S), default the Lyapunov equation's
    :math:`A_{cl}^\top P + P A_{cl} = -I`. ``iterations`` alternations at most (0: the
    candidate's level only), stopping when no half-width grows by ``tol`` (relative);
    ``backoff`` ∈ (0, 1): the fraction of ρ_max at which the multipliers are found (room
    for the next P); ``eps`` > 0 the strictness :math:`\dot V \le -\varepsilon\|\delta
    x\|^2`. ``progress(fraction, label)`` after each alternation.

    Raises ``ValueError`` when the loop's linearisation is not Hurwitz (no region to
    certify).
    """
    start = time.perf_counter()
    check_positive("eps", eps)
    check_positive("tol", tol)
    if not 0.0 < backoff < 1.0:
        raise ValueError(f"backoff must be in (0, 1); found {backoff!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
        raise ValueError(f"iterations must be an int >= 0; found {iterations!r}")
    loop = polynomial_loop(model, law, taylor_degree)
    eigenvalues = np.linalg.eigvals(loop.A)
    if np.max(eigenvalues.real) >= 0:
        raise ValueError(
            f"the closed loop is not locally stable (eigenvalues {np.round(eigenvalues, 4)}): "
            "there is no region of attraction to certify"
        )
    P = _initial_matrix(loop, lyapunov)
    level, solves = sos_level(loop, P, eps=eps)
    if level == 0.0:
        raise ValueError("no level set of the Lyapunov candidate could be certified")
    initial = _half_widths(P, level)
    best = (P, level, initial)
    history = [initial]
    done = 0
    for k in range(iterations):
        if not math.isfinite(level):
            break
        grown = _grow(loop, P, backoff * level, eps)
        solves += 2
        if grown is None:
            break
        grown_level, used = sos_level(loop, grown, eps=eps)
        solves += used
        done = k + 1
        widths = _half_widths(grown, grown_level)
        history.append(widths)
        if progress is not None:
            progress((k + 1) / iterations, "SOS alternations")
        improved = np.max(widths / best[2]) - 1.0
        if widths.min() > 0 and np.all(widths >= best[2] * (1 - 1e-9)):
            best = (grown, grown_level, widths)
        P, level = grown, grown_level
        if improved < tol:
            break
    P, level, widths = best
    return SosCertificate(
        level=float(level),
        lyapunov_matrix=P,
        x_op=law.x_op.copy(),
        half_widths=widths,
        initial_half_widths=initial,
        iterations=done,
        solves=solves,
        sos_time_s=time.perf_counter() - start,
        taylor_degree=taylor_degree,
        history=tuple(history),
    )


# --- validation and sampling on the true loop ----------------------------------------------


def validate(certificate: SosCertificate, converged, samples: int, seed: int) -> dict:
    """Simulate the true loop from ``samples`` seeded states drawn uniformly in the
    certified set; ``converged(states (B, n)) -> (B,) bool``. Returns
    ``{"validated_samples", "validation_failures", "failures"}`` (the failing states)."""
    rng = np.random.default_rng(seed)
    states = certificate.sample(samples, rng)
    ok = np.asarray(converged(states), bool)
    return {
        "validated_samples": int(samples),
        "validation_failures": int(np.count_nonzero(~ok)),
        "failures": states[~ok],
    }


_Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson_interval(successes: int, trials: int, z: float = _Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default)."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    spread = math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    half = z * spread / (1 + z * z / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


def sampled_fraction(converged, low, high, samples: int, seed: int) -> dict:
    """The converged fraction of ``samples`` seeded states uniform in the box
    [``low``, ``high``] (n,), with its 95 % Wilson interval."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    rng = np.random.default_rng(seed)
    states = rng.uniform(low, high, size=(samples, len(low)))
    ok = np.asarray(converged(states), bool)
    count = int(np.count_nonzero(ok))
    return {
        "samples": int(samples),
        "converged_fraction": count / samples,
        "confidence_interval": list(wilson_interval(count, samples)),
        "states": states,
        "converged": ok,
    }


def ray_halfwidths(converged, x_op, directions, r_max, steps: int = 12) -> np.ndarray:
    """Along each ray x_op + r·d (``directions`` (k, n), normalised here), the largest r ≤
    ``r_max`` found converging by ``steps`` bisection steps (all rays in one batch per
    step); r_max itself when it converges, 0 when none does down to r_max/2^steps."""
    x_op = np.asarray(x_op, float)
    d = np.atleast_2d(np.asarray(directions, float))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    r_max = np.broadcast_to(np.asarray(r_max, float), (len(d),)).copy()
    at_max = np.asarray(converged(x_op + r_max[:, None] * d), bool)
    lo, hi = np.where(at_max, r_max, 0.0), r_max.copy()
    open_ = ~at_max
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        ok = np.asarray(converged(x_op + mid[:, None] * d), bool)
        lo = np.where(open_ & ok, mid, lo)
        hi = np.where(open_ & ~ok, mid, hi)
    return lo


def basin_slice(converged, x_op, axes, extents, resolution: int = 41) -> dict:
    """A 2-D slice of the basin: states x_op + (a, b) on ``axes`` (i, j), a grid of
    ``resolution``² points over ±``extents`` (2,); returns the grid vectors and the
    (resolution, resolution) converged image (rows: axis j)."""
    x_op = np.asarray(x_op, float)
    i, j = axes
    a = np.linspace(-extents[0], extents[0], resolution)
    b = np.linspace(-extents[1], extents[1], resolution)
    A, Bm = np.meshgrid(a, b)
    states = np.tile(x_op, (A.size, 1))
    states[:, i] += A.ravel()
    states[:, j] += Bm.ravel()
    ok = np.asarray(converged(states), bool).reshape(A.shape)
    return {"axes": (int(i), int(j)), "a": a, "b": b, "converged": ok}


# --- one loop's basin report ----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RoaSpec:
    """A loop whose region of attraction is studied (``modelfirst analyze NAME --roa``).

    ``model`` a continuous :class:`~modelfirst.systems.plants.PlantModel`; ``law`` the
    :class:`~modelfirst.systems.batch.StateFeedbackLaw` closing it (its limits are the
    saturation; a ``period`` samples it in simulation, the certificate is for its
    continuous form); ``lyapunov`` the first SOS candidate's matrix (the LQR's S; None:
    the Lyapunov equation's); ``duration`` [s] and ``dt`` [s] of each simulation;
    ``tolerance`` (a number or (n,), state units): converged when the final state is this
    close to ``x_op``; ``box`` (n,) half-widths about ``x_op`` of the sampled box (and the
    rays' reach); ``slice_axes`` the two states of the 2-D slice; ``names`` the states'
    labels with units.
    """

    model: object
    law: StateFeedbackLaw
    box: np.ndarray
    lyapunov: np.ndarray | None = None
    duration: float = 10.0
    dt: float = 1e-3
    tolerance: object = 0.05
    slice_axes: tuple = (0, 1)
    names: tuple = ()

    def converged(self, states) -> np.ndarray:
        """(B,) bool: the true nonlinear loop from each state (B, n) ends within
        ``tolerance`` of ``x_op`` (:func:`~modelfirst.systems.batch.simulate_batch`)."""
        result = simulate_batch(self.model, self.law, states, self.duration, self.dt)
        return result.converged(self.law.x_op, self.tolerance, wrap=self.law.wrap)

    def trajectories(self, states, record_every: int = 10):
        """The loop's (t (K,), states (B, K, n)) from ``states``."""
        result = simulate_batch(
            self.model, self.law, states, self.duration, self.dt, record_every=record_every
        )
        return result.t, result.trajectory


def _converged_chunk(seed, first, count, spec: RoaSpec, states) -> np.ndarray:
    """:func:`~modelfirst.analysis.montecarlo.run_chunks`' chunk: ``spec.converged`` on
    ``states[first : first + count]`` (deterministic: the seed is not used)."""
    return spec.converged(states[first : first + count])


def _chunked(spec: RoaSpec, states, executor, chunk: int = 256) -> np.ndarray:
    """``spec.converged`` over ``states`` in chunks on ``executor`` (None: here)."""
    states = np.ascontiguousarray(states, float)
    if executor is None:
        return spec.converged(states)
    parts = run_chunks(
        _converged_chunk, len(states), chunk_size=chunk, seed=0, executor=executor,
        args=(spec, states),
    )  # fmt: skip
    return concatenate_chunks(parts)


def basin_report(
    spec: RoaSpec,
    *,
    samples: int = 2000,
    seed: int = 0,
    executor=None,
    iterations: int = 30,
    progress: Callable[[float, str], None] | None = None,
) -> dict:
    r"""Certified and sampled regions of attraction of one loop, and their consistency.

    Returns ``{"sos": {...}, "sampled": {...}, "consistent": bool}`` (JSON-ready, the
    keys of ``modelfirst analyze --roa --json``) plus ``"arrays"`` for figures (the
    samples, the slice image, boundary points). ``sos``: ``level``, ``lyapunov_matrix``,
    ``x_op``, ``half_widths``, ``initial_half_widths``, ``sos_time_s``, ``iterations``,
    ``validated_samples`` (samples/4 seeded states inside the certified set, simulated
    on the true loop) and ``validation_failures``. ``sampled``: ``samples`` in the box,
    ``converged_fraction`` with its 95 % ``confidence_interval``, ``ray_halfwidths``
    along ±each axis (bisection, out to the box or 1.1 × the certified half-width,
    whichever is further; a ray that converges at its end reports that end).
    ``consistent``: no validation failure and every certified half-width within the
    sampled one. ``executor`` (a
    ``concurrent.futures.Executor``) runs the simulations in chunks."""
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 4:
        raise ValueError(f"samples must be an int >= 4; found {samples!r}")

    def step(fraction, label):
        if progress is not None:
            progress(fraction, label)

    converged = lambda states: _chunked(spec, states, executor)  # noqa: E731
    certificate = certified_roa(
        spec.model,
        spec.law,
        lyapunov=spec.lyapunov,
        iterations=iterations,
        progress=lambda f, label: step(0.6 * f, label),
    )
    step(0.6, "validating the certificate")
    check = validate(certificate, converged, max(samples // 4, 1), seed)
    step(0.7, "sampling the basin")
    x_op, box = spec.law.x_op, np.asarray(spec.box, float)
    sampled = sampled_fraction(converged, x_op - box, x_op + box, samples, seed + 1)
    step(0.85, "rays")
    n = len(x_op)
    directions = np.vstack([np.eye(n), -np.eye(n)])
    reach = np.maximum(box, 1.1 * certificate.half_widths)  # rays go past the certificate
    rays = ray_halfwidths(converged, x_op, directions, np.tile(reach, 2))
    step(0.95, "slice")
    i, j = spec.slice_axes
    plane = np.linalg.inv(certificate.lyapunov_matrix[np.ix_([i, j], [i, j])])
    extent = np.maximum(box[[i, j]], 1.1 * np.sqrt(certificate.level * np.diag(plane)))
    image = basin_slice(converged, x_op, (i, j), extent)  # the certificate's slice inside
    widths = np.minimum(rays[:n], rays[n:])
    consistent = check["validation_failures"] == 0 and bool(
        np.all(certificate.half_widths <= widths * (1 + 1e-9))
    )
    step(1.0, "basin report")
    return {
        "sos": {
            "level": certificate.level,
            "lyapunov_matrix": certificate.lyapunov_matrix.tolist(),
            "x_op": x_op.tolist(),
            "half_widths": certificate.half_widths.tolist(),
            "initial_half_widths": certificate.initial_half_widths.tolist(),
            "taylor_degree": certificate.taylor_degree,
            "iterations": certificate.iterations,
            "sos_time_s": certificate.sos_time_s,
            "validated_samples": check["validated_samples"],
            "validation_failures": check["validation_failures"],
        },
        "sampled": {
            "samples": sampled["samples"],
            "converged_fraction": sampled["converged_fraction"],
            "confidence_interval": sampled["confidence_interval"],
            "ray_halfwidths": {"plus": rays[:n].tolist(), "minus": rays[n:].tolist()},
        },
        "consistent": consistent,
        "certificate": certificate,
        "arrays": {
            "sample_states": sampled["states"],
            "sample_converged": sampled["converged"],
            "validation_failures": check["failures"],
            "slice": image,
        },
    }
