"""What a scenario may use from its caller: a Meshcat to paint in, a progress bar."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

SPIN = 1e-3  # [s] of busy-waiting before each tick of a real-time run
IDLE_GUARD = 2e-4  # [s] before a tick no idle() call starts (one takes up to ~100 µs)


@dataclass(frozen=True)
class HardwareLink:
    """Where a hardware session talks: a mavutil URL, an optional signing key, a .tlog path."""

    url: str
    signing_key: bytes | None = None
    tlog: str | None = None


@dataclass
class Session:
    """Run-time services handed to a scenario.

    ``meshcat`` is ``None`` when nothing is drawn; ``progress_stream`` receives
    a one-line progress bar redrawn in place when it is a terminal (stderr from
    the CLI); otherwise nothing is drawn.
    """

    meshcat: Meshcat | None = None
    progress_stream: TextIO | None = None
    hardware: HardwareLink | None = None  # set by `modelfirst hw`: drive the real (or sim) board
    monitor: object = None  # a hardware scenario's LinkMonitor (status lines while running)
    link: object = None  # the MavlinkLink a hardware scenario opened (`modelfirst hw` closes it)
    idle: Callable[[object], None] | None = None  # (root context) while a real-time run waits
    interrupted_at: float | None = None  # [s] simulated time a real-time run was stopped (Ctrl-C)
    _last: int = field(default=-1, repr=False)

    def progress(self, fraction: float, label: str = "") -> None:
        """Report progress in [0, 1]; redraws only when the percentage changes."""
        if self.progress_stream is None or not self.progress_stream.isatty():
            return
        percent = int(100 * min(max(fraction, 0.0), 1.0))
        if percent == self._last:
            return
        self._last = percent
        bar = "#" * (percent // 5) + "." * (20 - percent // 5)
        end = "\n" if percent == 100 else ""
        self.progress_stream.write(f"\r[{bar}] {percent:3d}% {label}{end}")
        self.progress_stream.flush()

    def quiet(self) -> Session:
        """A session for inner simulations of a search: no Meshcat, no progress bar."""
        return Session()

    def simulate(
        self,
        diagram,
        context,
        t_final: float,
        *,
        label="simulating",
        steps=50,
        accuracy=1e-6,
        realtime: float | None = None,
    ):
        """Advance a ``Simulator`` to ``t_final`` [s] in ``steps`` chunks, showing progress.

        The error-controlled integrator (Drake's default RK3) runs at the given
        relative ``accuracy``; a forced publish at the end lets loggers record
        the final state.

        ``realtime`` = a tick [s] paces the simulation at the wall clock (hardware
        sessions; every periodic event of the diagram must be a multiple of the
        tick): each ``AdvanceTo(k·tick)`` starts when the wall clock reaches
        ``k·tick``, after a sleep that stops ``SPIN`` short of it and a spin for the
        rest, which calls :attr:`idle` with the root context over and over (a bridge
        parses what arrives and rehearses its step there) until ``IDLE_GUARD`` before
        the tick, so that the tick does not wait for one. Unlike Drake's own pacing,
        which sleeps *after* a step's publish events, the publishes of ``k·tick`` then
        happen at that wall time, and a core that spun is awake and warm. With a
        :attr:`monitor`, a status line goes to the progress stream every second.
        Ctrl-C ends a real-time run early but normally: the loggers keep what they
        have, :attr:`interrupted_at` says when, and the caller reports as usual.
        """
        simulator = Simulator(diagram, context)
        simulator.get_mutable_integrator().set_target_accuracy(accuracy)
        simulator.Initialize()
        if realtime is None:
            for k in range(1, steps + 1):
                simulator.AdvanceTo(t_final * k / steps)
                self.progress(k / steps, label)
        else:
            try:
                self._paced(simulator, context, t_final, realtime, label)
            except KeyboardInterrupt:
                self.interrupted_at = context.get_time()
                if self.progress_stream is not None:
                    print(f"interrupted at t={self.interrupted_at:.2f}s", file=self.progress_stream)
        diagram.ForcedPublish(context)
        return simulator

    def _paced(self, simulator, context, t_final, tick, label):
        ticks = round(t_final / tick)
        per_second = max(1, round(1.0 / tick))
        origin = time.perf_counter() - context.get_time()
        for k in range(1, ticks + 1):
            target = origin + k * tick
            if (wait := target - time.perf_counter() - SPIN) > 0:
                time.sleep(wait)
            while (left := target - time.perf_counter()) > 0:
                if self.idle is not None and left > IDLE_GUARD:
                    self.idle(context)
            simulator.AdvanceTo(k * tick)
            if k % per_second == 0:
                self._status(context, k / ticks, label)

    def _status(self, context, fraction, label):
        if self.monitor is None or self.progress_stream is None:
            self.progress(fraction, label)
            return
        line = self.monitor.line(context)
        print(f"t={context.get_time():6.1f}s {line}", file=self.progress_stream, flush=True)


def cli_session(*, meshcat: bool) -> Session:
    return Session(meshcat=Meshcat() if meshcat else None, progress_stream=sys.stderr)
