"""Reusable diagram builders shared by the scenarios."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from diagrams.session import Session
from systems.plants import Plant, PlantModel

LOG_PERIOD = 1.0 / 256.0


def run_open_loop(
    model: PlantModel,
    command,
    t_final: float,
    *,
    session: Session,
    x0=None,
    logged=("state",),
    painter: Callable | None = None,
    extra: Callable | None = None,
):
    """Simulate ``model`` under a constant input; return ``{port: (t, values)}``.

    ``painter(meshcat)`` builds a painter (its input is wired by name to the
    plant output of the same name) when the session has a Meshcat.
    ``extra(builder, plant)`` may add blocks and return ``{name: output_port}``
    to be logged as well. Logs are sampled every 1/256 s; ``values`` has shape
    ``(samples, size)``.
    """
    builder = DiagramBuilder()
    plant = builder.AddSystem(Plant(model))
    source = builder.AddSystem(ConstantVectorSource(np.asarray(command, float)))
    builder.Connect(source.get_output_port(), plant.GetInputPort(model.input_port_name))
    ports = {name: plant.GetOutputPort(name) for name in logged}
    if extra is not None:
        ports.update(extra(builder, plant))
    loggers = {name: LogVectorOutput(port, builder, LOG_PERIOD) for name, port in ports.items()}
    if painter is not None and session.meshcat is not None:
        view = builder.AddSystem(painter(session.meshcat))
        name = view.get_input_port().get_name()
        builder.Connect(plant.GetOutputPort(name), view.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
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
