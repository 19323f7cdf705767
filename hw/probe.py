"""Loop timing of a real-time session: wall-clock stamps of a periodic event, the cost
of a bridge's events, the status line."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import LeafSystem

from modelfirst.hw.machine import LINK_STATUS_FIELDS, CommandFault, Phase
from modelfirst.systems.validation import check_choice, check_positive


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


class StepTimer:
    """The wall-clock cost [s] of every call of a bridge's events, by event (a diagnostic,
    like :class:`WallClockProbe`'s stamps: the lists are the measurement, not state of
    the diagram).

    Pass it as ``MavlinkBridge(..., step_timer=timer)``; ``costs`` then holds, call by
    call, ``"receive"`` (the update: poll and state machine), ``"requests"`` (the
    COMMAND_LONG publish), ``"setpoint"`` and ``"heartbeat"`` (publishes).

    Example
    -------
    >>> timer = StepTimer()
    >>> square = timer.timed("receive", lambda x: x * x)
    >>> square(3), len(timer.costs["receive"])
    (9, 1)
    """

    EVENTS = ("receive", "requests", "setpoint", "heartbeat")

    def __init__(self):
        self.costs: dict[str, list[float]] = {event: [] for event in self.EVENTS}

    def timed(self, event: str, handler):
        """``handler``, appending the duration of each call to ``costs[event]``."""
        costs = self.costs[check_choice("event", event, self.EVENTS)]

        def run(*args):
            start = time.perf_counter()
            result = handler(*args)
            costs.append(time.perf_counter() - start)
            return result

        return run

    def step_costs(self, events=("receive", "requests", "setpoint"), steps=slice(None)):
        """[s] the sum of ``events``' costs, call by call (the k-th call of each; as many
        as the shortest has), over the calls ``steps``."""
        columns = [self.costs[check_choice("event", e, self.EVENTS)][steps] for e in events]
        n = min(len(column) for column in columns)
        return np.sum([column[:n] for column in columns], axis=0)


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


class LinkMonitor:
    """One status line of a running hardware session: phase, link, loop rate, jitter.

    ``line(root_context)`` reads the bridge's ``link_status`` and the probe's stamps
    of the last second; ``statustext(severity, text)`` is the bridge's
    ``on_statustext`` hook (the autopilot's messages, printed as they come).
    """

    def __init__(self, bridge, stamps: list, period: float, stream):
        self.bridge, self.stamps, self.period, self.stream = bridge, stamps, period, stream

    def line(self, root_context) -> str:
        values = self.bridge.GetOutputPort("link_status").Eval(
            self.bridge.GetMyContextFromRoot(root_context)
        )
        status = dict(zip(LINK_STATUS_FIELDS, values, strict=True))
        recent = self.stamps[-round(1.0 / self.period) - 1 :]
        timing = jitter_stats(recent, self.period)
        refused = self.bridge.link.send_errors
        fault = CommandFault(int(status["command_fault"]))
        return (
            f"{Phase(int(status['phase'])).name:14s} "
            f"link={'up' if status['connected'] else 'DOWN'} "
            f"armed={int(status['armed'])} hb_age={status['heartbeat_age_s']:.2f}s "
            f"loop={timing['loop_rate_hz']:.1f}Hz jitter_p99={timing['jitter_p99_ms']:.2f}ms "
            f"lost={int(status['messages_lost'])} rejected={int(status['rejected_frames'])} "
            f"denials={int(status['denials'])} timeouts={int(status['request_timeouts'])}"
            + (f" COMMAND={fault.name}" if fault else "")
            + (f" SEND_ERRORS={refused}" if refused else "")
        )

    def statustext(self, severity: int, text: str):
        if self.stream is not None:
            print(f"  autopilot [{severity}]: {text}", file=self.stream, flush=True)
