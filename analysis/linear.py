"""Linearisation of any Drake System about an operating point, ports named."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import InputPortIndex, OutputPortIndex
from pydrake.systems.primitives import FirstOrderTaylorApproximation, Linearize


def _port_index(system, kind: str, name: str | None):
    count = system.num_input_ports() if kind == "input" else system.num_output_ports()
    get = system.get_input_port if kind == "input" else system.get_output_port
    names = [get(i).get_name() for i in range(count)]
    if name is None:
        if count > 1:
            label = system.get_name() or type(system).__name__
            raise ValueError(f"{label} has {count} {kind} ports; name one of: {', '.join(names)}")
        return None if count == 0 else 0
    if name not in names:
        raise ValueError(f"unknown {kind} port {name!r}; valid: {', '.join(names)}")
    return names.index(name)


def linearize(
    system,
    x0,
    u0,
    *,
    input_port: str | None = None,
    output_port: str | None = None,
    equilibrium=True,
):
    r"""Linear model :math:`\dot{\delta x} = A\delta x + B\delta u` (and C, D) about (x0, u0).

    Ports are chosen by name (required when the system has several). The
    state goes into the (root) context, the input port is fixed at ``u0``.
    With ``equilibrium=True`` Drake's ``Linearize`` checks that (x0, u0) is an
    equilibrium and refuses otherwise; ``equilibrium=False`` returns the
    first-order Taylor approximation (with its affine terms) anywhere.
    Returns a Drake ``LinearSystem`` (``AffineSystem`` off equilibrium);
    discrete-time systems give the discrete linearisation.
    """
    context = system.CreateDefaultContext()
    x0 = np.asarray(x0, float)
    if context.num_continuous_states():
        context.SetContinuousState(x0)
    else:
        context.SetDiscreteState(x0)
    u_index = _port_index(system, "input", input_port)
    y_index = _port_index(system, "output", output_port)
    if u_index is not None:
        system.get_input_port(u_index).FixValue(context, np.asarray(u0, float))
    kwargs = {
        "input_port_index": InputPortIndex(u_index) if u_index is not None else None,
        "output_port_index": OutputPortIndex(y_index) if y_index is not None else None,
    }
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    if equilibrium:
        return Linearize(system, context, **kwargs)
    return FirstOrderTaylorApproximation(system, context, **kwargs)
