"""Simulation helpers every layer uses: the run-time services handed to a scenario
(:class:`Session`: a Meshcat to paint in, a progress bar, paced real-time runs, the tally
of plant input faults) and the diagram builders the scenarios share
(:func:`simulate_plant`, :func:`feedback`, :func:`constant_input`, :func:`run_open_loop`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from modelfirst.systems.plants import Plant, PlantModel
from modelfirst.systems.plants.base import SymbolicPlant

SPIN = 1e-3  # [s] of busy-waiting before each tick of a real-time run
IDLE_GUARD = 2e-4  # [s] before a tick no idle() call starts (one takes up to ~100 µs)


@dataclass
class InputFaults:
    """What the simulations of a :class:`Session` found at their plants' inputs.

    ``count`` is the sum, over every counting :class:`~modelfirst.systems.plants.Plant`
    (``count_input_faults=True``) of every simulated diagram, of the ``input_faults`` the
    plant gained during the simulation (times a non-finite input was replaced by the safe
    input: see the Plant's docstring); ``counted`` is the number of such plant
    simulations and ``uncounted`` the number of plants simulated without a counter (their
    substitutions, if any, are unknown). A session and its :meth:`Session.quiet` sessions
    share one tally.
    """

    count: int = 0
    counted: int = 0
    uncounted: int = 0

    def since(self, before: InputFaults) -> InputFaults:
        """The faults found after the snapshot ``before`` (a copy taken earlier)."""
        return InputFaults(
            self.count - before.count,
            self.counted - before.counted,
            self.uncounted - before.uncounted,
        )

    def copy(self) -> InputFaults:
        return InputFaults(self.count, self.counted, self.uncounted)


def plants_in(system) -> list:
    """Every float :class:`~modelfirst.systems.plants.Plant` in ``system`` (itself, or
    inside a Diagram at any depth), in the diagram's order; a ``backend="symbolic"`` plant
    (a :class:`~modelfirst.systems.plants.base.SymbolicPlant`, which counts no faults)
    is one plant too, so that a session reports its faults as uncounted."""
    if isinstance(system, Plant | SymbolicPlant):
        return [system]
    if isinstance(system, Diagram):
        return [plant for child in system.GetSystems() for plant in plants_in(child)]
    return []


def _fault_counts(plants, root_context) -> list[int]:
    return [
        round(plant.GetOutputPort("input_faults").Eval(plant.GetMyContextFromRoot(root_context))[0])
        for plant in plants
    ]


@dataclass
class Session:
    """Run-time services handed to a scenario.

    ``meshcat`` is ``None`` when nothing is drawn; ``progress_stream`` receives
    a one-line progress bar redrawn in place when it is a terminal (stderr from
    the CLI); otherwise nothing is drawn. ``input_faults`` tallies the plant input
    faults of every diagram :meth:`simulate` runs (:class:`InputFaults`).
    """

    meshcat: Meshcat | None = None
    progress_stream: TextIO | None = None
    hardware: object = (
        None  # a ``modelfirst.hw.session.HardwareLink``: drive the board, not the plant
    )
    monitor: object = None  # a hardware scenario's LinkMonitor (status lines while running)
    link: object = None  # the MavlinkLink a hardware scenario opened (`modelfirst hw` closes it)
    bridge_state: Callable[[object], object] | None = None  # (root context) -> a bridge's state
    root_context: object = None  # the context of the last simulate() (the session end reads it)
    idle: Callable[[object], None] | None = None  # (root context) while a real-time run waits
    interrupted_at: float | None = None  # [s] simulated time a real-time run was stopped (Ctrl-C)
    input_faults: InputFaults = field(default_factory=InputFaults)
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
        """A session for inner simulations of a search: no Meshcat, no progress bar; its
        plant input faults go to this session's tally."""
        return Session(input_faults=self.input_faults)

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
        until=None,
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

        ``until(context) -> bool``, optional, is asked after each chunk (each second of a
        real-time run): True ends the run there (a robot at its goal), and the loggers
        end at that time.

        At the end, every :class:`~modelfirst.systems.plants.Plant` of the diagram goes
        into :attr:`input_faults`: a counting plant with the ``input_faults`` it gained
        in this run (so a context simulated again is not counted twice), any other as
        uncounted.
        """
        self.root_context = context
        plants = plants_in(diagram)
        counting = [plant for plant in plants if plant.counts_input_faults]
        before = _fault_counts(counting, context)
        simulator = Simulator(diagram, context)
        simulator.get_mutable_integrator().set_target_accuracy(accuracy)
        simulator.Initialize()
        if realtime is None:
            for k in range(1, steps + 1):
                simulator.AdvanceTo(t_final * k / steps)
                self.progress(k / steps, label)
                if until is not None and until(context):
                    break
        else:
            try:
                self._paced(simulator, context, t_final, realtime, label, until)
            except KeyboardInterrupt:
                self.interrupted_at = context.get_time()
                if self.progress_stream is not None:
                    print(f"interrupted at t={self.interrupted_at:.2f}s", file=self.progress_stream)
        diagram.ForcedPublish(context)
        after = _fault_counts(counting, context)
        self.input_faults.count += sum(after) - sum(before)
        self.input_faults.counted += len(counting)
        self.input_faults.uncounted += len(plants) - len(counting)
        return simulator

    def _paced(self, simulator, context, t_final, tick, label, until):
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
                if until is not None and until(context):
                    break

    def _status(self, context, fraction, label):
        if self.monitor is None or self.progress_stream is None:
            self.progress(fraction, label)
            return
        line = self.monitor.line(context)
        print(f"t={context.get_time():6.1f}s {line}", file=self.progress_stream, flush=True)


LOG_PERIOD = 1.0 / 256.0


def simulate_plant(
    model: PlantModel,
    t_final: float,
    *,
    session: Session,
    drive: Callable,
    x0=None,
    logged=("state",),
    painter: Callable | None = None,
    seed: int | None = None,
    log_period: float = LOG_PERIOD,
):
    """Build ``Plant(model, count_input_faults=True)`` + whatever ``drive`` adds,
    simulate, return the logs.

    ``drive(builder, plant)`` connects the plant's input (and anything else)
    and returns ``{name: output_port}`` to log besides the plant outputs
    named in ``logged`` (``"input_faults"`` is one). ``painter(meshcat)`` builds a
    painter wired by name to the plant output of the same name, when the session has
    a Meshcat. ``seed`` seeds every random source (``SetRandomContext``). Returns
    ``{name: (t, values)}`` with ``values`` of shape ``(samples, size)``; the session
    tallies the plant's input faults (:attr:`Session.input_faults`).
    """
    builder = DiagramBuilder()
    plant = builder.AddSystem(Plant(model, count_input_faults=True))
    ports = {name: plant.GetOutputPort(name) for name in logged}
    ports.update(drive(builder, plant) or {})
    loggers = {name: LogVectorOutput(port, builder, log_period) for name, port in ports.items()}
    if painter is not None and session.meshcat is not None:
        view = builder.AddSystem(painter(session.meshcat))
        name = view.get_input_port().get_name()
        builder.Connect(plant.GetOutputPort(name), view.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    if seed is not None:
        diagram.SetRandomContext(context, RandomGenerator(seed))
    if x0 is not None:
        plant_context = plant.GetMyMutableContextFromRoot(context)
        if model.period is None:
            plant_context.SetContinuousState(np.asarray(x0, float))
        else:
            plant_context.SetDiscreteState(0, np.asarray(x0, float))  # group 0: the plant's
    session.simulate(diagram, context, t_final, label=type(model).__name__)
    logs = {}
    for name, logger in loggers.items():
        log = logger.FindLog(context)
        logs[name] = (log.sample_times(), log.data().T)
    return logs


def constant_input(value):
    """A ``drive`` for :func:`simulate_plant`: a constant input on the plant's only input."""

    def drive(builder, plant):
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, float)))
        builder.Connect(source.get_output_port(), plant.get_input_port())
        return {}

    return drive


def feedback(
    controller,
    *,
    measured: str = "state",
    controller_input: str = "measurement",
    reference=None,
    measure: Callable | None = None,
    log_control: bool = True,
    logged_outputs=(),
):
    """A ``drive`` closing the loop: plant ``measured`` → controller ``controller_input``,
    and the controller's output named as the plant's input (``control`` for a plant's
    input vector, ``command`` for a mobile base's (v, ω)) → that input; a constant
    ``reference`` if given.

    ``measure(builder, port) -> port`` may insert sensors (noise, delay, an estimator)
    between the plant output and the controller. The controller's output is logged under
    the input's name (unless ``log_control`` is False), and so are its ``logged_outputs``
    (e.g. ``("status",)``).
    """

    def drive(builder, plant):
        block = builder.AddSystem(controller)
        port = plant.GetOutputPort(measured)
        if measure is not None:
            port = measure(builder, port)
        builder.Connect(port, block.GetInputPort(controller_input))
        name = plant.get_input_port().get_name()
        builder.Connect(block.GetOutputPort(name), plant.get_input_port())
        if reference is not None:
            source = builder.AddSystem(ConstantVectorSource(np.asarray(reference, float)))
            builder.Connect(source.get_output_port(), block.GetInputPort("reference"))
        logged = (name,) * log_control + tuple(logged_outputs)
        return {output: block.GetOutputPort(output) for output in logged}

    return drive


def run_open_loop(
    model: PlantModel, command, t_final: float, *, session: Session, extra=None, **kwargs
):
    """Simulate ``model`` under a constant input (see :func:`simulate_plant`).

    ``extra(builder, plant)`` may add blocks (sensors) and return ports to log.
    """
    constant = constant_input(command)

    def drive(builder, plant):
        constant(builder, plant)
        return extra(builder, plant) if extra is not None else {}

    return simulate_plant(model, t_final, session=session, drive=drive, **kwargs)
