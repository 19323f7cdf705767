r"""Gain, phase and delay margins of a SISO loop transfer L, exact on a state-space model.

Convention: negative feedback, the closed loop is :math:`L/(1 + L)` and the
critical point is −1. No frequency grid is scanned: for a state-space loop
:math:`L(s) = C(sI - A)^{-1}B + D` (minimal realisation, balanced first)

- the gain crossovers, :math:`|L(j\omega)| = 1`, are the imaginary-axis zeros
  of :math:`1 - L(-s)L(s)`: the eigenvalues of a (Hamiltonian) pencil, which
  also covers :math:`|D| = 1`;
- the phase crossovers, :math:`L(j\omega)` real, are the imaginary-axis zeros
  of :math:`L(s) - L(-s)`, again a pencil;
- discrete loops (period T) use the same pencils in z, with :math:`L(1/z)` in
  place of :math:`L(-s)`, and the unit circle :math:`z = e^{j\omega T}`,
  :math:`0 \le \omega \le \pi/T`.

Every candidate is refined by Newton's method on the exact frequency response
and kept only when it verifies (:math:`|L| = 1`, or :math:`L < 0` real).
The real-axis ends count as phase crossovers when L is negative there:
ω = 0, ω = π/T (discrete) and, for a biproper continuous loop with D < 0,
ω = ∞ (the Nyquist curve ends on the negative axis: scaling L by 1/|D|
makes the closed loop lose a pole at infinity).

Selection, as python-control's ``stability_margins``: the gain margin closest
to 0 dB and the phase margin of smallest magnitude. The delay margin is
:math:`\min_i (PM_i \bmod 360°)/\omega_i` over the gain crossovers, defined for
a stable closed loop (0 when the closed loop is unstable, or when
:math:`|L(j\infty)| = |D| \ge 1` in continuous time: then any dead time
destabilises). Every crossover is returned. A continuous dead time
``delay_s`` multiplies L by :math:`e^{-j\omega\tau}`: the gain crossovers stay,
their phase margins drop by :math:`\omega\tau`, and the phase crossovers of the
delayed loop are isolated by a branch-and-bound on the phase (its slope is
bounded from the poles and zeros) and refined by Brent's method.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg
import scipy.signal
from scipy.optimize import brentq

from modelfirst.analysis.linear import check_period, controllability_staircase
from modelfirst.systems.validation import check_positive, check_vector, state_space

_EPS = np.finfo(float).eps
_MAX_CROSSINGS = 100  # phase crossovers listed with a continuous dead time
_SMALL_GAIN = 1e-4  # with a dead time, phase crossovers are searched until |L| < this


@dataclass(frozen=True)
class GainCrossover:
    """A frequency where |L(jω)| = 1.

    phase_margin_deg: 180° + ∠L(jω), wrapped to [−180°, 180°);
    delay_margin_s: the dead time that moves L(jω) onto −1, (PM mod 360°)/ω [s].
    """

    frequency_rad_s: float
    phase_margin_deg: float
    delay_margin_s: float


@dataclass(frozen=True)
class PhaseCrossover:
    """A frequency where L(jω) is real and negative; gain margin −20 log10 |L(jω)| [dB].

    The frequency may be 0, π/T (Nyquist, discrete) or ``inf`` (continuous, D < 0).
    """

    frequency_rad_s: float
    gain_margin_db: float


@dataclass(frozen=True)
class Margins:
    """Margins of a loop (all frequencies in rad/s, also for a discrete loop).

    gain_db: the gain margin closest to 0 dB (inf: L never real negative);
    phase_deg: the phase margin of smallest magnitude (inf: |L| never crosses 1);
    delay_s: the delay margin [s] (inf: no gain crossover; 0: the closed loop is
    unstable, or |D| ≥ 1 in continuous time); gain_crossover_rad_s and
    phase_crossover_rad_s: where the selected margins are (NaN if none);
    gain_crossovers, phase_crossovers: every crossover, by frequency;
    closed_loop_stable: L/(1 + L) (with the dead time) is stable;
    dead_time_s: the ``delay_s`` analysed; delay_samples: delay_s / period
    (discrete loops: the loop stays stable for every whole number of extra
    samples below it); phase_crossovers_complete: False when, with a
    continuous dead time, the list was cut at 100 crossovers or (biproper
    loop) at a high frequency; nyquist_delay_s (discrete loops with
    |L(e^{jπ})| ≥ 1): the dead time at which the Nyquist-frequency end of
    the curve reaches −1, T·arccos(−1/L(e^{jπ}))/π < T, also a bound on
    delay_s (one extra sample may destabilise such a loop).
    """

    gain_db: float
    phase_deg: float
    delay_s: float
    gain_crossover_rad_s: float
    phase_crossover_rad_s: float
    gain_crossovers: tuple[GainCrossover, ...] = ()
    phase_crossovers: tuple[PhaseCrossover, ...] = ()
    closed_loop_stable: bool = True
    period_s: float | None = None
    dead_time_s: float = 0.0
    delay_samples: float | None = None
    phase_crossovers_complete: bool = True
    nyquist_delay_s: float | None = None

    def as_dict(self) -> dict:
        return asdict(self)


class FrequencyResponse:
    """Exact frequency response of a SISO state-space model (ω in rad/s)."""

    def __init__(self, A, B, C, D=None, period: float | None = None):
        A, B, C, D = state_space(A, B, C, D)
        if B.shape[1] != 1 or C.shape[0] != 1:
            raise ValueError(f"margins need a SISO loop; found {C.shape[0]}×{B.shape[1]}")
        self.A, self.B, self.C, self.D = A, B, C, D
        self.period = check_period(period)

    def point(self, omega: float) -> complex:
        """s = jω, or z = e^{jωT}."""
        return 1j * omega if self.period is None else np.exp(1j * omega * self.period)

    def __call__(self, omega):
        omega = np.atleast_1d(np.asarray(omega, float))
        return np.array([self.value(w)[0] for w in omega], complex)

    def value(self, omega: float) -> tuple[complex, complex]:
        """(L(jω), dL/dω); inf at a pole."""
        n = self.A.shape[0]
        if n == 0:
            return complex(self.D[0, 0]), 0j
        s = self.point(omega)
        M = s * np.eye(n) - self.A
        try:
            x = np.linalg.solve(M, self.B)
            y = np.linalg.solve(M, x)
        except np.linalg.LinAlgError:
            return complex(np.inf), 0j
        value = complex((self.C @ x)[0, 0] + self.D[0, 0])
        ds = 1j if self.period is None else 1j * self.period * s
        return value, complex(-(self.C @ y)[0, 0] * ds)

    def grid(self, points: int = 3000) -> np.ndarray:
        """Log grid 1e-3·ω_min … 1e3·ω_max around the poles and zeros (below Nyquist)."""
        eig = np.concatenate([np.linalg.eigvals(self.A), _zeros(self.A, self.B, self.C, self.D)])
        if self.period is not None:
            eig = np.log(eig[eig != 0].astype(complex)) / self.period
        mags = np.abs(eig[np.abs(eig) > 1e-9]) if eig.size else np.array([])
        low = 1e-3 * (mags.min() if mags.size else 1.0)
        high = 1e3 * (mags.max() if mags.size else 1.0)
        if self.period is not None:
            high = min(high, np.pi / self.period * (1 - 1e-9))
            low = min(low, high * 1e-6)
        return np.logspace(np.log10(low), np.log10(high), points)


# --- realisations ------------------------------------------------------------------------


def _zeros(A, B, C, D) -> np.ndarray:
    """Finite invariant zeros of a SISO (A, B, C, D): the Rosenbrock pencil."""
    n = A.shape[0]
    if n == 0:
        return np.zeros(0, complex)
    M = np.block([[A, B], [C, D]])
    N = scipy.linalg.block_diag(np.eye(n), np.zeros((1, 1)))
    return _finite_eigenvalues(M, N)


def _finite_eigenvalues(M, N) -> np.ndarray:
    if not M.size:
        return np.zeros(0, complex)
    alpha, beta = scipy.linalg.eig(M, N, right=False, homogeneous_eigvals=True)
    scale = max(1.0, np.linalg.norm(M, 1))
    finite = np.abs(beta) > 1e3 * _EPS * np.abs(alpha) + 1e-300
    with np.errstate(all="ignore"):
        values = alpha[finite] / beta[finite]
    values = values[np.isfinite(values) & (np.abs(values) < 1e12 * scale)]
    return values.astype(complex)


def _balanced(A, B, C, D):
    """Diagonal similarity (powers of 2) balancing [[A, B], [C, D]]; L is unchanged."""
    n = A.shape[0]
    if n == 0:
        return A, B, C
    Mb, _ = scipy.linalg.matrix_balance(np.block([[A, B], [C, D]]), permute=False)
    return Mb[:n, :n], Mb[:n, n:], Mb[n:, :n]


def _minimal(A, B, C):
    """Controllable, then observable part, by orthogonal staircases (hidden modes removed)."""
    if A.shape[0] == 0:
        return A, B, C
    st = controllability_staircase(A, B)
    r = st.rank
    A1, B1, C1 = st.A[:r, :r], st.B[:r], C @ st.T[:, :r]
    if r == 0:
        return A1, B1, C1
    so = controllability_staircase(A1.T, C1.T)
    q = so.rank
    return so.A[:q, :q].T, (so.T.T @ B1)[:q], so.B[:q].T


def _transfer_function(num, den):
    """(num, den) checked and stripped of leading zeros (descending powers of s or z)."""
    num = np.trim_zeros(np.atleast_1d(check_vector("num", np.atleast_1d(num))), "f")
    den = np.trim_zeros(np.atleast_1d(check_vector("den", np.atleast_1d(den))), "f")
    if den.size == 0:
        raise ValueError("den must have a nonzero coefficient; found all zeros")
    return (num if num.size else np.zeros(1)), den


# --- crossings ----------------------------------------------------------------------------


def _gain_pencil(A, B, C, D, period):
    r"""Pencil whose finite eigenvalues are the zeros of 1 − L(s)L(−s) (or L(z)L(1/z))."""
    n = A.shape[0]
    d = D[0, 0]
    Z = np.zeros((n, n))
    z1, zc = np.zeros((n, 1)), np.zeros((1, n))
    last = np.hstack([-d * C, -C, np.full((1, 1), 1.0 - d * d)])
    if period is None:
        M = np.block([[A, Z, B], [-B @ C, -A, -d * B], [last]])
        N = scipy.linalg.block_diag(np.eye(2 * n), np.zeros((1, 1)))
    else:
        M = np.block([[A, Z, B], [Z, np.eye(n), z1], [last]])
        N = np.block([[np.eye(n), Z, z1], [B @ C, A, d * B], [zc, zc, np.zeros((1, 1))]])
    return M, N


def _phase_pencil(A, B, C, period):
    r"""Pencil whose finite eigenvalues are the zeros of L(s) − L(−s) (or L(z) − L(1/z))."""
    n = A.shape[0]
    Z = np.zeros((n, n))
    z1, zc = np.zeros((n, 1)), np.zeros((1, n))
    last = np.hstack([C, -C, np.zeros((1, 1))])
    if period is None:
        M = np.block([[A, Z, B], [Z, -A, -B], [last]])
        N = scipy.linalg.block_diag(np.eye(2 * n), np.zeros((1, 1)))
    else:
        M = np.block([[A, Z, B], [Z, np.eye(n), z1], [last]])
        N = np.block([[np.eye(n), Z, z1], [Z, A, B], [zc, zc, np.zeros((1, 1))]])
    return M, N


def _candidates(eigenvalues, period, w_max) -> list[float]:
    """Frequencies of the eigenvalues near the imaginary axis (or the unit circle)."""
    out = []
    for lam in eigenvalues:
        if period is None:
            if abs(lam.real) <= 1e-3 * abs(lam) and abs(lam.imag) > 0:
                out.append(abs(lam.imag))
        elif abs(abs(lam) - 1.0) <= 1e-3 and abs(np.angle(lam)) > 0:
            out.append(min(abs(np.angle(lam)) / period, w_max))
    return out


def _newton(response, w, residual, w_max):
    """Newton's method on residual(L, dL) -> (g, g'); returns (w, |g|)."""
    best_w, best_g = w, np.inf
    for _ in range(12):
        L, dL = response.value(w)
        if not np.isfinite(L) or L == 0:
            break
        g, dg = residual(L, dL)
        if abs(g) < best_g:
            best_w, best_g = w, abs(g)
        if dg == 0 or not np.isfinite(dg):
            break
        step = g / dg
        w_next = w - step
        if not 0.0 < w_next <= w_max:
            break
        if abs(step) <= 4 * _EPS * w:
            break
        w = w_next
    return best_w, best_g


def _gain_residual(L, dL):
    return np.log(abs(L)), (dL / L).real


def _phase_residual(L, dL):
    return float(np.angle(-L)), (dL / L).imag


def _refine(response, candidates, residual, w_max, tol=1e-7):
    """Newton-refined roots that verify (|residual| ≤ tol) and are crossings.

    A crossing changes the residual's sign: that is checked on each side, at a
    distance below the gap to the neighbouring roots. It rejects the touches
    (|L| tangent to 1, or L tangent to the real axis: double roots, found to
    √ε, and the even-symmetric ends ω = 0 and π/T, whose rounded copies land
    just inside) and keeps two genuine crossings however close.
    """
    found = []
    for w0 in candidates:
        w, g = _newton(response, w0, residual, w_max)
        if g <= tol:
            found.append(w)
    found = _unique(found)

    def sign(w):
        L, dL = response.value(w)
        return np.sign(residual(L, dL)[0]) if np.isfinite(L) and L != 0 else 0.0

    out = []
    for i, w in enumerate(found):
        gaps = [abs(w - found[j]) for j in (i - 1, i + 1) if 0 <= j < len(found)]
        delta = min([1e-6 * w, *(0.3 * gap for gap in gaps)])
        if delta > 0 and w + delta <= w_max and sign(w - delta) * sign(w + delta) < 0:
            out.append(w)
    return out


def _unique(ws, rtol=1e-12) -> list[float]:
    out = []
    for w in sorted(ws):
        if not out or w - out[-1] > rtol * max(w, 1e-300):
            out.append(w)
    return out


# --- continuous dead time: phase crossovers by branch and bound ---------------------------


def _slope_bound(roots, lo, hi, tau):
    """Bound on |d/dω (∠L(jω) − ωτ)| over [lo, hi] from the poles and zeros of L."""
    total = tau
    for r in roots:
        a, b = abs(r.real), r.imag
        d = 0.0 if lo <= b <= hi else min(abs(b - lo), abs(b - hi))
        if a > 0:
            total += a / (a * a + d * d)
    return total


def _delayed_phase_crossings(evaluate, roots, tau, w_hi, limit):
    """ω in (0, w_hi] where L(jω)e^{−jωτ} is real negative (continuous loop).

    Branch and bound: on [ω1, ω2] the phase moves at most ``_slope_bound``·(ω2 − ω1),
    so an interval whose ends are farther from the negative real axis (in angle)
    than that holds no crossover; the others are halved until the phase moves
    less than 90° across them, where a sign change brackets exactly one root.
    """

    def offset(w):  # angle of −L e^{−jωτ}: 0 on the negative real axis
        return float(np.angle(-evaluate(w) * np.exp(-1j * w * tau)))

    on_axis = sorted(
        abs(r.imag) for r in roots if abs(r.real) <= 1e-12 * max(1.0, abs(r)) and r.imag != 0
    )
    cuts = [0.0] + [b for b in on_axis if 0.0 < b < w_hi] + [w_hi]
    found = []
    for lo, hi in itertools.pairwise(cuts):
        gap = 1e-10 * max(hi, 1e-300)
        a, b = lo + gap, hi - (gap if hi < w_hi else 0.0)
        if b <= a:
            continue
        stack = [(a, b, offset(a), offset(b))]
        while stack and len(found) < limit:
            w1, w2, s1, s2 = stack.pop()
            width = w2 - w1
            lip = _slope_bound(roots, w1, w2, tau)
            if abs(s1) + abs(s2) > lip * width * (1.0 + 1e-6) + 1e-12:
                continue  # the phase cannot reach the negative real axis in between
            if lip * width < np.pi / 2 or width <= 1e-13 * w2:
                if s1 * s2 < 0:
                    found.append(brentq(offset, w1, w2, xtol=1e-15 * w2, rtol=4 * _EPS))
                elif s1 == 0.0:
                    found.append(w1)
                continue
            mid = 0.5 * (w1 + w2) if w1 <= 0 or w2 / w1 < 4 else np.sqrt(w1 * w2)
            s_mid = offset(mid)
            stack.append((mid, w2, s_mid, s2))  # the lower half is popped first
            stack.append((w1, mid, s1, s_mid))
        if len(found) >= limit:
            break
    return _unique(found), len(found) >= limit


# --- the margins ---------------------------------------------------------------------------


def _wrap_pm(angle_deg: float) -> float:
    return float(np.remainder(angle_deg, 360.0) - 180.0)


def _delay(pm_deg: float, w: float) -> float:
    if w == 0:
        return 0.0 if pm_deg == 0 else np.inf
    return float(np.deg2rad(np.remainder(pm_deg, 360.0)) / w)


def _closed_loop_stable(A, B, C, D, period) -> bool:
    d = D[0, 0]
    if abs(1.0 + d) <= 1e-12:
        return False  # 1 + L(∞) = 0: the closed loop is not proper (ill-posed)
    if A.shape[0] == 0:
        return True
    eig = np.linalg.eigvals(A - B @ C / (1.0 + d))
    return bool(np.all(np.abs(eig) < 1.0) if period is not None else np.all(eig.real < 0.0))


def _delayed_realisation(A, B, C, D, steps: int):
    """L(z)·z^{-steps}: a shift register of ``steps`` samples in front of the loop."""
    n = A.shape[0]
    S = np.eye(steps, k=-1)
    e_last = np.zeros((1, steps))
    e_last[0, -1] = 1.0
    A_d = np.block([[A, B @ e_last], [np.zeros((steps, n)), S]])
    B_d = np.vstack([np.zeros((n, 1)), np.eye(steps, 1)])
    C_d = np.hstack([C, D @ e_last])
    return A_d, B_d, C_d, np.zeros((1, 1))


def loop_margins(
    A=None,
    B=None,
    C=None,
    D=None,
    period: float | None = None,
    *,
    num=None,
    den=None,
    delay_s: float = 0.0,
) -> Margins:
    r"""Gain, phase and delay margins of the loop transfer L, with every crossover.

    Parameters
    ----------
    A, B, C, D : array_like
        A SISO state-space loop :math:`L = C(sI - A)^{-1}B + D` (D optional), or
    num, den : array_like
        its transfer function, coefficients in descending powers of s (or z),
        proper or not (an improper L is analysed through 1/L: same crossovers).
        Give exactly one of the two forms.
    period : float, optional
        Sample period T [s] (> 0) of a discrete loop; None: continuous time.
    delay_s : float
        Dead time τ [s] ≥ 0 in the loop, :math:`L(s)e^{-s\tau}`. For a discrete
        loop it must be a whole number of periods (it is then exact:
        :math:`z^{-\tau/T}`).

    Returns
    -------
    Margins
        The selected margins (backwards compatible fields) and every
        :class:`GainCrossover` and :class:`PhaseCrossover`.

    Examples
    --------
    L = 4/s: crossover at 4 rad/s, phase margin 90°, delay margin π/8 s.

    >>> m = loop_margins([[0.0]], [[1.0]], [[4.0]])
    >>> round(m.phase_deg, 6), round(m.delay_s, 6)
    (90.0, 0.392699)
    """
    period = check_period(period)
    tau = check_positive("delay_s", delay_s, allow_zero=True)
    A, B, C, D, closed_poly = _loop_realisation(A, B, C, D, num, den, period)
    improper = closed_poly is not None
    if tau > 0 and period is not None:
        steps = round(tau / period)
        if abs(steps * period - tau) > 1e-9 * max(tau, period):
            raise ValueError(
                "delay_s must be a whole number of periods for a discrete loop; "
                f"found {tau} s at period {period} s"
            )
        A, B, C, D = _delayed_realisation(A, B, C, D, steps)
    if A.shape[0] == 0 and np.any(D) and not (tau > 0 and period is None):
        raise ValueError(
            f"A has no states: L is the static gain D = {D[0, 0]:.6g}, which has no "
            "crossover frequency; give a dynamic loop (or a dead time delay_s)"
        )
    if improper:
        stable = _roots_stable(closed_poly, period)
    else:
        stable = _closed_loop_stable(A, B, C, D, period)
    core = FrequencyResponse(*_minimal(*_balanced(A, B, C, D)), D, period)
    Am, Bm, Cm = core.A, core.B, core.C
    d = float(D[0, 0])
    w_max = np.inf if period is None else np.pi / period
    ends = [0.0] + ([w_max] if period is not None else [])

    def loop_value(w, with_delay=True):
        """L(jω) (times e^{−jωτ} for a continuous dead time), from the minimal realisation."""
        if w == np.inf:
            return complex(d)
        value = core.value(w)[0]
        value = 1.0 / value if improper else value
        if with_delay and period is None and tau > 0:
            value *= np.exp(-1j * w * tau)
        return value

    gain_pencil = _finite_eigenvalues(*_gain_pencil(Am, Bm, Cm, D, period))
    gain_w = _refine(core, _candidates(gain_pencil, period, w_max), _gain_residual, w_max)
    gain_w += [e for e in ends if abs(core.value(e)[0] + 1.0) <= 1e-9]  # L = −1 exactly

    poles_m = np.linalg.eigvals(Am) if Am.size else np.zeros(0, complex)
    zeros_m = _zeros(Am, Bm, Cm, D)
    complete = True
    if tau > 0 and period is None:
        phase_w, complete = _dead_time_phase_crossings(
            lambda w: loop_value(w, False), poles_m, zeros_m, gain_w, tau, improper
        )
    else:
        phase_pencil = _finite_eigenvalues(*_phase_pencil(Am, Bm, Cm, period))
        phase_w = _refine(core, _candidates(phase_pencil, period, w_max), _phase_residual, w_max)
    for e in ends:  # the real-axis ends, where L is finite, nonzero and negative
        if _pole_or_zero_at(core, core.point(e)):
            continue
        L0 = core.value(e)[0]
        if L0.real < 0 and abs(L0.imag) <= 1e-9 * abs(L0):
            phase_w.append(e)
    if period is None and tau == 0 and d < 0 and not improper:
        phase_w.append(np.inf)  # the Nyquist curve ends at D < 0 on the negative real axis

    gains = []
    for w in sorted(gain_w):
        pm = _wrap_pm(np.angle(loop_value(w), deg=True))
        gains.append(GainCrossover(float(w), pm, _delay(pm, w)))
    phases = tuple(
        PhaseCrossover(float(w), float(-20.0 * np.log10(abs(loop_value(w)))))
        for w in sorted(phase_w)
    )
    if tau > 0 and period is None:
        # As τ grows from 0, closed-loop roots cross the imaginary axis only at a gain
        # crossover ω_i, at the delays (PM_i mod 360°)/ω_i + 2πk/ω_i: the loop stays
        # stable below the smallest (when |D| < 1: a retarded or stable neutral loop).
        undelayed = [_delay(_wrap_pm(np.angle(loop_value(w, False), deg=True)), w) for w in gain_w]
        stable = stable and not improper and abs(d) < 1.0 and tau < min(undelayed, default=np.inf)

    gain_db, w_pc = np.inf, np.nan
    if phases:
        k = int(np.argmin([abs(p.gain_margin_db) for p in phases]))
        gain_db, w_pc = phases[k].gain_margin_db, phases[k].frequency_rad_s
    phase_deg, w_gc, delay = np.inf, np.nan, np.inf
    if gains:
        k = int(np.argmin([abs(g.phase_margin_deg) for g in gains]))
        phase_deg, w_gc = gains[k].phase_margin_deg, gains[k].frequency_rad_s
        delay = min(g.delay_margin_s for g in gains)
    nyquist_delay = None
    if period is not None and not _pole_or_zero_at(core, -1.0):
        # The Nyquist point L(e^{jπ}) = r is real; a dead time τ turns it into
        # r e^{−jπτ/T} and, closing the (no longer closed) Nyquist curve there,
        # the encirclement count changes when Re = −1: at τ = T arccos(−1/r)/π when
        # |r| ≥ 1. Whole samples of delay flip the sign of r: one may destabilise
        # a loop whose crossovers all have a large delay margin.
        r = core.value(w_max)[0].real
        if abs(r) >= 1.0:
            nyquist_delay = float(period * np.arccos(np.clip(-1.0 / r, -1.0, 1.0)) / np.pi)
            delay = min(delay, nyquist_delay)
    if not stable or (period is None and (improper or abs(d) >= 1.0)):
        delay = 0.0  # unstable, or any dead time destabilises (|L(j∞)| ≥ 1)
    return Margins(
        gain_db=float(gain_db),
        phase_deg=float(phase_deg),
        delay_s=float(delay),
        gain_crossover_rad_s=float(w_gc),
        phase_crossover_rad_s=float(w_pc),
        gain_crossovers=tuple(gains),
        phase_crossovers=phases,
        closed_loop_stable=bool(stable),
        period_s=period,
        dead_time_s=tau,
        delay_samples=None if period is None else float(delay / period),
        phase_crossovers_complete=complete,
        nyquist_delay_s=nyquist_delay,
    )


def _loop_realisation(A, B, C, D, num, den, period):
    """(A, B, C, D, closed-loop polynomial or None): a state space for L, or for 1/L when
    the transfer function is improper (then the closed-loop polynomial is num + den)."""
    if num is None and den is None:
        if A is None:
            raise ValueError("give the loop as (A, B, C, D) or as num=..., den=...")
        r = FrequencyResponse(A, B, C, D, period)
        return r.A, r.B, r.C, r.D, None
    if any(x is not None for x in (A, B, C, D)):
        raise ValueError("give either (A, B, C, D) or (num, den), not both")
    if num is None or den is None:
        raise ValueError("a transfer function needs both num and den")
    num, den = _transfer_function(num, den)
    if not np.any(num):  # L = 0
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.zeros((1, 1)), None
    if max(num.size, den.size) == 1:
        raise ValueError(
            f"num/den is the static gain {num[0] / den[0]:.6g}, which has no crossover "
            "frequency; give a dynamic loop"
        )
    if num.size <= den.size:
        return (*scipy.signal.tf2ss(num, den), None)
    if period is not None:
        raise ValueError(
            f"num/den is improper (degree {num.size - 1} over {den.size - 1}): "
            "a discrete loop must be causal"
        )
    return (*scipy.signal.tf2ss(den, num), np.polyadd(num, den))


def _pole_or_zero_at(response, point) -> bool:
    """Is s (or z) = ``point`` a pole or a zero of the minimal realisation?

    Decided on the smallest singular value of pI − A and of the Rosenbrock
    matrix (backward stable), not on computed eigenvalues: a multiple pole
    (s³ in the denominator) is computed ε^(1/3) away from where it is.
    """
    A, B, C, D = response.A, response.B, response.C, response.D
    n = A.shape[0]
    if n == 0:
        return D[0, 0] == 0
    tol = 1e3 * n * _EPS * max(1.0, np.linalg.norm(A, 2), abs(point))
    pencil = point * np.eye(n) - A
    if np.linalg.svd(pencil, compute_uv=False)[-1] <= tol:
        return True
    rosenbrock = np.block([[pencil, -B], [C, D]])
    scale = max(1.0, np.linalg.norm(rosenbrock, 2))
    return bool(np.linalg.svd(rosenbrock, compute_uv=False)[-1] <= 1e3 * (n + 1) * _EPS * scale)


def _roots_stable(poly, period) -> bool:
    roots = np.roots(poly)
    return bool(np.all(np.abs(roots) < 1.0) if period is not None else np.all(roots.real < 0.0))


def _dead_time_phase_crossings(evaluate, poles, zeros, gain_w, tau, improper):
    """Phase crossovers of L(jω)e^{−jωτ} (continuous): (frequencies, complete)."""
    roots = np.concatenate([poles, zeros])
    scale = max([1.0, *np.abs(roots), *gain_w])
    relative_degree = (poles.size - zeros.size) * (-1 if improper else 1)
    n = roots.size
    w_hi = 10.0 * scale
    complete = True
    if relative_degree >= 1:
        # Beyond w ≥ 10·max|root|, |L(jω)| ≤ |L(jW)|·(11/9)^n: search until that is small.
        while abs(evaluate(w_hi)) * (11 / 9) ** n >= _SMALL_GAIN and w_hi < 1e12 * scale:
            w_hi *= 2.0
    else:
        w_hi = 1e3 * scale
        complete = False  # |L(j∞)| = |D| > 0 (or ∞): infinitely many crossovers
    found, truncated = _delayed_phase_crossings(evaluate, roots, tau, w_hi, _MAX_CROSSINGS)
    lo = w_hi
    while not found and lo < 1e12 * scale:  # none yet: the first one, however small |L|
        found, truncated = _delayed_phase_crossings(evaluate, roots, tau, 10 * lo, 1)
        found = [w for w in found if w > lo] or []
        lo *= 10
    return found, complete and not truncated
