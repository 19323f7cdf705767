"""What a scenario may use from its caller: a Meshcat to paint in, a progress bar."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator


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
        realtime: bool = False,
    ):
        """Advance a ``Simulator`` to ``t_final`` [s] in ``steps`` chunks, showing progress.

        The error-controlled integrator (Drake's default RK3) runs at the given
        relative ``accuracy``; a forced publish at the end lets loggers record
        the final state. ``realtime`` paces the simulation at the wall clock
        (hardware sessions); then, with a :attr:`monitor`, a status line goes to
        the progress stream every second.
        """
        simulator = Simulator(diagram, context)
        simulator.get_mutable_integrator().set_target_accuracy(accuracy)
        if realtime:
            simulator.set_target_realtime_rate(1.0)
            steps = max(1, int(np.ceil(t_final)))
        simulator.Initialize()
        for k in range(1, steps + 1):
            simulator.AdvanceTo(t_final * k / steps)
            if realtime and self.monitor is not None and self.progress_stream is not None:
                line = self.monitor.line(context)
                print(f"t={context.get_time():6.1f}s {line}", file=self.progress_stream, flush=True)
            else:
                self.progress(k / steps, label)
        diagram.ForcedPublish(context)
        return simulator


def cli_session(*, meshcat: bool) -> Session:
    return Session(meshcat=Meshcat() if meshcat else None, progress_stream=sys.stderr)
