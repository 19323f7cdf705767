"""Small identification fits used by scenarios: circles and first-order steps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def fit_circle(points) -> tuple[np.ndarray, float]:
    r"""Least-squares circle through ``(k, 2)`` points (Kåsa's algebraic fit).

    Solves :math:`x^2 + y^2 + D x + E y + F = 0` in the least-squares sense;
    exact for points on a circle. Returns ``(centre, radius)`` [m].
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
        raise ValueError(f"points must have shape (k >= 3, 2); found {pts.shape}")
    design = np.column_stack([pts, np.ones(len(pts))])
    rhs = -(pts**2).sum(axis=1)
    (d, e, f), *_ = np.linalg.lstsq(design, rhs, rcond=None)
    centre = -0.5 * np.array([d, e])
    return centre, float(np.sqrt(centre @ centre - f))


@dataclass(frozen=True)
class FirstOrderStep:
    """A step response read as ``K (1 − e^{−(t − t0)/τ})``: gain, τ [s], step time t0 [s]."""

    gain: float
    time_constant: float
    step_time: float


def fit_first_order_step(t, y, *, step_size: float, step_time: float = 0.0) -> FirstOrderStep:
    r"""Static gain from the final value; τ from a least-squares fit of
    :math:`\ln(1 - y/y_\infty) = -(t - t_0)/\tau` over the 5–95 % part of the rise.

    Exact for a first-order response whatever the sampling (no interpolation
    of a crossing). ``y`` must start at rest and have settled by the end.
    """
    t, y = np.asarray(t, float), np.asarray(y, float)
    if t.shape != y.shape or t.ndim != 1 or t.size < 3:
        raise ValueError(f"t and y must be equal 1-D arrays; found {t.shape} and {y.shape}")
    final = y[-1]
    if final == 0.0:
        raise ValueError("the response has no final value to fit (y[-1] = 0)")
    ratio = y / final
    rising = (t >= step_time) & (ratio > 0.05) & (ratio < 0.95)
    if np.count_nonzero(rising) < 2:
        raise ValueError("too few samples between 5 % and 95 % of the final value")
    slope, _ = np.polyfit(t[rising], np.log1p(-ratio[rising]), 1)
    return FirstOrderStep(float(final / step_size), float(-1.0 / slope), float(step_time))


@dataclass(frozen=True)
class FirstOrderPlusDelay:
    """``K e^{−θs} / (τ s + 1)``: gain, time constant τ [s], delay θ [s]."""

    gain: float
    time_constant: float
    delay: float


def fit_first_order_plus_delay(
    t, y, *, step_size: float, step_time: float = 0.0
) -> FirstOrderPlusDelay:
    r"""Smith's two-point method: with :math:`t_{28}` and :math:`t_{63}` the times the
    response reaches 28.3 % and 63.2 % of its final value after the step,
    :math:`\tau = \tfrac32 (t_{63} - t_{28})` and :math:`\theta = t_{63} - \tau`
    (exact for a first-order-plus-delay response)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    if t.shape != y.shape or t.ndim != 1 or t.size < 3:
        raise ValueError(f"t and y must be equal 1-D arrays; found {t.shape} and {y.shape}")
    base = np.interp(step_time, t, y)
    rise = y - base
    final = rise[-1]
    if final == 0.0:
        raise ValueError("the response has no final value to fit")

    def crossing(fraction):
        level = fraction * abs(final)
        after = np.flatnonzero((t >= step_time) & (np.abs(rise) >= level))
        if after.size == 0 or after[0] == 0:
            raise ValueError(f"the response never reaches {fraction:.1%} of its final value")
        k = after[0]
        return float(np.interp(level, np.abs(rise[k - 1 : k + 1]), t[k - 1 : k + 1]))

    t28, t63 = crossing(1 - np.exp(-1 / 3)), crossing(1 - np.exp(-1))
    tau = 1.5 * (t63 - t28)
    return FirstOrderPlusDelay(float(final / step_size), tau, float(t63 - step_time - tau))
