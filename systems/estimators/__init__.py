"""Estimators: discrete Luenberger observer, Kalman filters (time-varying, extended)."""

from systems.estimators.kalman import (
    DiscreteKalmanFilter,
    ExtendedKalmanFilter,
    TimeVaryingKalmanFilter,
    rk4_step,
)
from systems.estimators.luenberger import DiscreteObserver

__all__ = [
    "DiscreteKalmanFilter",
    "DiscreteObserver",
    "ExtendedKalmanFilter",
    "TimeVaryingKalmanFilter",
    "rk4_step",
]
