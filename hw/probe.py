"""Loop timing of a real-time session: wall-clock stamps of a periodic event."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import LeafSystem

from systems._util import check_positive


class WallClockProbe(LeafSystem):
    """Appends ``time.perf_counter()`` to ``stamps`` at every period [s] (a diagnostic:
    the list is the measurement, not state of the diagram)."""

    def __init__(self, stamps: list, *, period: float = 0.01):
        super().__init__()
        self.period = check_positive("period", period)
        self._stamps = stamps
        self.DeclarePeriodicPublishEvent(
            self.period, 0.0, lambda context: self._stamps.append(time.perf_counter())
        )


def jitter_stats(stamps, period: float) -> dict:
    """Loop rate and period jitter (|Δt − period|) of recorded stamps, in ms."""
    dt = np.diff(np.asarray(stamps, float))
    if dt.size == 0:
        return {
            "loop_rate_hz": 0.0,
            "jitter_median_ms": np.nan,
            "jitter_p99_ms": np.nan,
            "jitter_max_ms": np.nan,
        }
    error = np.abs(dt - period) * 1e3
    return {
        "loop_rate_hz": float(1.0 / np.mean(dt)),
        "jitter_median_ms": float(np.median(error)),
        "jitter_p99_ms": float(np.percentile(error, 99)),
        "jitter_max_ms": float(error.max()),
    }
