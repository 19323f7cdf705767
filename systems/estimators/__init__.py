"""Estimators: discrete Luenberger observer, Kalman filters (time-varying, extended)."""

from systems.estimators.difference import BackwardDifference
from systems.estimators.kalman import (
    DiscreteKalmanFilter,
    ExtendedKalmanFilter,
    TimeVaryingKalmanFilter,
    rk4_step,
)
from systems.estimators.luenberger import DiscreteObserver

__all__ = [
    "BackwardDifference",
    "DiscreteKalmanFilter",
    "DiscreteObserver",
    "ExtendedKalmanFilter",
    "TimeVaryingKalmanFilter",
    "rk4_step",
]
