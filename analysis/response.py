"""Step and ramp response metrics, and the second-order formulas to compare with."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class StepMetrics:
    """Metrics of a step response from ``y0`` towards ``reference``.

    overshoot_percent: peak beyond the final value, in % of the step amplitude;
    settling_time_s: last time |y − y_final| > 2 % of the amplitude (2 % band);
    rise_time_s: 10 % → 90 % of the final value; static_error: reference − y_final;
    static_error_ratio: that error over the reference step.
    """

    final_value: float
    overshoot_percent: float
    peak_time_s: float
    rise_time_s: float
    settling_time_s: float
    static_error: float
    static_error_ratio: float

    def as_dict(self) -> dict:
        return asdict(self)


def _crossing(t, y, level):
    """First time the (monotone-start) signal reaches ``level``, interpolated."""
    idx = np.flatnonzero(y >= level)
    if idx.size == 0:
        return np.nan
    k = idx[0]
    if k == 0:
        return float(t[0])
    return float(np.interp(level, [y[k - 1], y[k]], [t[k - 1], t[k]]))


def step_metrics(t, y, reference: float, *, y0: float = 0.0, band: float = 0.02) -> StepMetrics:
    """Metrics of a sampled step response (the last sample is taken as settled)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    if t.shape != y.shape or t.ndim != 1 or t.size < 3:
        raise ValueError(f"t and y must be equal 1-D arrays; found {t.shape} and {y.shape}")
    for name, values in (("t", t), ("y", y)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ValueError(
                f"{name} must be finite; found {values[bad[0]]} at index {bad[0]} "
                f"({bad.size} non-finite samples)"
            )
    if np.any(np.diff(t) < 0):
        k = int(np.flatnonzero(np.diff(t) < 0)[0])
        raise ValueError(
            f"t must be non-decreasing; found t[{k}] = {t[k]} > t[{k + 1}] = {t[k + 1]}"
        )
    for name, value in (("reference", reference), ("y0", y0)):
        if not np.isfinite(value):
            raise ValueError(f"{name} must be finite; found {value}")
    step = reference - y0
    if step == 0:
        raise ValueError("reference equals the initial value: no step to measure")
    sign = np.sign(step)
    # Work on the normalised response going up from 0.
    z = sign * (y - y0)
    final = z[-1]
    peak = int(np.argmax(z))
    overshoot = max(0.0, (z[peak] - final) / abs(final)) * 100.0 if final != 0 else np.inf
    rise = _crossing(t, z, 0.9 * final) - _crossing(t, z, 0.1 * final)
    outside = np.flatnonzero(np.abs(z - final) > band * abs(step))
    settling = 0.0 if outside.size == 0 else float(t[min(outside[-1] + 1, t.size - 1)])
    y_final = y0 + sign * final
    error = reference - y_final
    return StepMetrics(
        final_value=float(y_final),
        overshoot_percent=float(overshoot),
        peak_time_s=float(t[peak]),
        rise_time_s=float(rise),
        settling_time_s=settling,
        static_error=float(error),
        static_error_ratio=float(error / step),
    )


def ramp_error(t, y, slope: float, *, y0: float = 0.0) -> float:
    """Tracking error at the end of a ramp reference ``y0 + slope·t``."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    return float(y0 + slope * t[-1] - y[-1])


def second_order_overshoot(damping: float) -> float:
    r"""Overshoot [%] of :math:`\omega_n^2/(s^2 + 2\zeta\omega_n s + \omega_n^2)`:
    :math:`100\,e^{-\pi\zeta/\sqrt{1-\zeta^2}}` (0 for ζ ≥ 1)."""
    if damping >= 1.0:
        return 0.0
    return float(100.0 * np.exp(-np.pi * damping / np.sqrt(1.0 - damping**2)))


def second_order_settling_time(damping: float, natural_frequency: float) -> float:
    """The course's 2 % settling estimate ``4 / (ζ ω_n)`` [s]."""
    return float(4.0 / (damping * natural_frequency))
