"""Trapezoidal (and triangular) velocity profiles, as data and as a Drake trajectory."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from modelfirst.systems.validation import check_positive


@dataclass(frozen=True)
class TrapezoidalProfile:
    r"""Rest-to-rest motion over ``distance`` with ``|v| ≤ v_max``, ``|a| ≤ a_max``.

    Accelerate at ``a_max``, cruise at ``v_max``, decelerate at ``a_max`` and
    stop exactly at ``distance``. When ``distance < v_max² / a_max`` the cruise
    phase vanishes and the profile is triangular with peak
    :math:`v_p = \sqrt{d\,a_{max}}`. Negative distances move backwards.

    Units: m, m/s, m/s² (or rad, rad/s, rad/s² for a joint).
    """

    distance: float
    v_max: float
    a_max: float

    def __post_init__(self):
        if not np.isfinite(self.distance):
            raise ValueError(f"distance must be finite; found {self.distance}")
        check_positive("v_max", self.v_max)
        check_positive("a_max", self.a_max)

    @property
    def peak_velocity(self) -> float:
        """Largest speed reached [m/s]: ``min(v_max, sqrt(|d| a_max))``."""
        return float(min(self.v_max, np.sqrt(abs(self.distance) * self.a_max)))

    @property
    def triangular(self) -> bool:
        """True when ``v_max`` is never reached (no cruise phase)."""
        return bool(self.peak_velocity < self.v_max)

    @property
    def accel_time(self) -> float:
        return self.peak_velocity / self.a_max

    @property
    def cruise_time(self) -> float:
        if self.triangular or self.peak_velocity == 0.0:
            return 0.0
        return (abs(self.distance) - self.peak_velocity * self.accel_time) / self.peak_velocity

    @property
    def duration(self) -> float:
        return 2.0 * self.accel_time + self.cruise_time

    def _breaks(self):
        ta = self.accel_time
        return np.array([0.0, ta, ta + self.cruise_time, self.duration])

    def position(self, t):
        """Position at time(s) ``t`` [s]; held at ``distance`` after the end."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        a, vp, ta = self.a_max, self.peak_velocity, self.accel_time
        t_dec = ta + self.cruise_time
        tau = np.maximum(t - t_dec, 0.0)
        s = np.where(
            t < ta,
            0.5 * a * t**2,
            0.5 * a * ta**2 + vp * (np.minimum(t, t_dec) - ta) + vp * tau - 0.5 * a * tau**2,
        )
        return np.sign(self.distance) * s

    def velocity(self, t):
        """Velocity at time(s) ``t`` [s]."""
        t = np.asarray(t, dtype=float)
        speed = np.minimum.reduce(
            [self.a_max * t, np.full_like(t, self.peak_velocity), self.a_max * (self.duration - t)]
        )
        return np.sign(self.distance) * np.where((t < 0) | (t > self.duration), 0.0, speed)

    def trajectory(self) -> PiecewisePolynomial:
        """The exact profile as a Drake ``PiecewisePolynomial`` (for ``TrajectorySource``).

        Each phase is a quadratic; a cubic Hermite segment through the phase's
        end positions and velocities reproduces it exactly.
        """
        breaks = np.unique(self._breaks())
        if breaks.size < 2:  # zero distance: hold still for one second
            breaks = np.array([0.0, 1.0])
        return PiecewisePolynomial.CubicHermite(
            breaks, self.position(breaks)[None, :], self.velocity(breaks)[None, :]
        )
