"""Reusable diagram builders shared by the scenarios."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from modelfirst.diagrams.session import Session
from modelfirst.systems.plants import Plant, PlantModel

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
    """Build ``Plant(model)`` + whatever ``drive`` adds, simulate, return the logs.

    ``drive(builder, plant)`` connects the plant's input (and anything else)
    and returns ``{name: output_port}`` to log besides the plant outputs
    named in ``logged``. ``painter(meshcat)`` builds a painter wired by name
    to the plant output of the same name, when the session has a Meshcat.
    ``seed`` seeds every random source (``SetRandomContext``). Returns
    ``{name: (t, values)}`` with ``values`` of shape ``(samples, size)``.
    """
    builder = DiagramBuilder()
    plant = builder.AddSystem(Plant(model))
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
            plant_context.SetDiscreteState(np.asarray(x0, float))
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
):
    """A ``drive`` closing the loop: plant ``measured`` → ``controller_input``,
    controller ``control`` → plant input, a constant ``reference`` if given.

    ``measure(builder, port) -> port`` may insert sensors (noise, delay,
    an estimator) between the plant output and the controller.
    """

    def drive(builder, plant):
        block = builder.AddSystem(controller)
        port = plant.GetOutputPort(measured)
        if measure is not None:
            port = measure(builder, port)
        builder.Connect(port, block.GetInputPort(controller_input))
        builder.Connect(block.GetOutputPort("control"), plant.get_input_port())
        if reference is not None:
            source = builder.AddSystem(ConstantVectorSource(np.asarray(reference, float)))
            builder.Connect(source.get_output_port(), block.GetInputPort("reference"))
        return {"control": block.GetOutputPort("control")} if log_control else {}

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
