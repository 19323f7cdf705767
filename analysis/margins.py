r"""Gain, phase and delay margins of a SISO loop transfer L, exact on a state-space model.

Convention: negative feedback, the closed loop is :math:`L/(1 + L)` and the
critical point is −1. Crossings are bracketed on a dense logarithmic grid and
refined with Brent's method on the exact frequency response
:math:`L(j\omega) = C(j\omega I - A)^{-1}B + D` (or :math:`z = e^{j\omega T}`).
The selection matches python-control's ``stability_margins``: the gain margin
closest to 0 dB, the phase margin of smallest magnitude; the delay margin is
the smallest :math:`PM_i/\omega_{c,i}` over gain crossovers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import brentq

from modelfirst.analysis.linear import state_space


@dataclass(frozen=True)
class Margins:
    gain_db: float  # inf: the phase never reaches −180°
    phase_deg: float  # inf: |L| never crosses 1
    delay_s: float  # inf without gain crossover; 0 when the loop is already unstable there
    gain_crossover_rad_s: float
    phase_crossover_rad_s: float

    def as_dict(self) -> dict:
        return asdict(self)


class FrequencyResponse:
    """Exact frequency response of a SISO state-space model."""

    def __init__(self, A, B, C, D=None, period: float | None = None):
        A, B, C, D = state_space(A, B, C, D)
        if B.shape[1] != 1 or C.shape[0] != 1:
            raise ValueError(f"margins need a SISO loop; found {C.shape[0]}×{B.shape[1]}")
        self.A, self.B, self.C, self.D, self.period = A, B, C, D, period

    def __call__(self, omega):
        omega = np.atleast_1d(np.asarray(omega, float))
        n = self.A.shape[0]
        points = 1j * omega if self.period is None else np.exp(1j * omega * self.period)
        out = np.empty(omega.shape, complex)
        for k, s in enumerate(points):
            out[k] = (self.C @ np.linalg.solve(s * np.eye(n) - self.A, self.B))[0, 0] + self.D[0, 0]
        return out

    def at_point(self, omega: float) -> complex | None:
        """L at a real-axis end (ω = 0 or Nyquist) when finite and on the negative real axis."""
        n = self.A.shape[0]
        s = 1j * omega if self.period is None else np.exp(1j * omega * self.period)
        M = s * np.eye(n) - self.A
        if np.linalg.cond(M) > 1e12:
            return None
        value = (self.C @ np.linalg.solve(M, self.B))[0, 0] + self.D[0, 0]
        return value if value.real < 0 and abs(value.imag) < 1e-9 * abs(value) else None

    def grid(self, points: int = 3000) -> np.ndarray:
        """Log grid 1e-3·ω_min … 1e3·ω_max around the poles (below Nyquist if discrete)."""
        eig = np.linalg.eigvals(self.A)
        if self.period is not None:
            eig = np.log(eig[eig != 0].astype(complex)) / self.period
        mags = np.abs(eig[np.abs(eig) > 1e-9]) if eig.size else np.array([])
        low = 1e-3 * (mags.min() if mags.size else 1.0)
        high = 1e3 * (mags.max() if mags.size else 1.0)
        if self.period is not None:
            high = min(high, np.pi / self.period * (1 - 1e-9))
            low = min(low, high * 1e-6)
        return np.logspace(np.log10(low), np.log10(high), points)


def loop_margins(A, B, C, D=None, period: float | None = None) -> Margins:
    """Margins of the loop transfer ``L`` given as (A, B, C, D), continuous or discrete."""
    response = FrequencyResponse(A, B, C, D, period)
    w = response.grid()
    L = response(w)

    def refine(fn, i):
        return brentq(fn, w[i], w[i + 1], xtol=1e-14 * w[i + 1], rtol=1e-12)

    def imag(x):
        return response(x)[0].imag

    def mag(x):
        return np.log(abs(response(x)[0]))

    phase_x = [refine(imag, i) for i in np.flatnonzero(np.diff(np.sign(L.imag)) != 0)]
    # The real axis is also met at ω = 0 (finite DC gain) and, discrete, at Nyquist.
    ends = [0.0] + ([np.pi / period] if period is not None else [])
    for x in ends:
        with np.errstate(all="ignore"):
            value = response.at_point(x)
        if value is not None:
            phase_x.append(x)
    phase_x = [x for x in phase_x if response.at_point(x) is not None or response(x)[0].real < 0]
    gain_x = [refine(mag, i) for i in np.flatnonzero(np.diff(np.sign(np.abs(L) - 1.0)) != 0)]

    gain_db, w_pc = np.inf, np.nan
    if phase_x:
        gms = np.array([1.0 / abs(response(x)[0]) for x in phase_x])
        k = int(np.argmin(np.abs(np.log(gms))))
        gain_db, w_pc = float(20 * np.log10(gms[k])), float(phase_x[k])
    phase_deg, w_gc, delay = np.inf, np.nan, np.inf
    if gain_x:
        pms = np.array(
            [np.remainder(np.angle(response(x)[0], deg=True), 360.0) - 180.0 for x in gain_x]
        )
        k = int(np.argmin(np.abs(pms)))
        phase_deg, w_gc = float(pms[k]), float(gain_x[k])
        delays = [np.deg2rad(pm) / x if pm > 0 else 0.0 for pm, x in zip(pms, gain_x, strict=True)]
        delay = float(min(delays))
    return Margins(gain_db, phase_deg, delay, w_gc, w_pc)
