"""Estimators: discrete Luenberger observer, Kalman filters (time-varying, extended)."""

from modelfirst.systems.estimators.difference import BackwardDifference
from modelfirst.systems.estimators.kalman import (
    DiscreteKalmanFilter,
    ExtendedKalmanFilter,
    TimeVaryingKalmanFilter,
)
from modelfirst.systems.estimators.luenberger import DiscreteObserver

__all__ = [
    "BackwardDifference",
    "DiscreteKalmanFilter",
    "DiscreteObserver",
    "ExtendedKalmanFilter",
    "TimeVaryingKalmanFilter",
]
