"""Measurement imperfections: seeded Gaussian noise, quantisation (delay: Drake's
``DiscreteTimeDelay``)."""

from __future__ import annotations

import numpy as np
from pydrake.common import RandomDistribution
from pydrake.systems.framework import LeafSystem
from pydrake.systems.primitives import Adder, MatrixGain, RandomSource

from modelfirst.systems.validation import check_positive, check_vector


def AddGaussianNoise(builder, port, sigma, *, period: float):
    r"""Add :math:`\mathcal N(0, \sigma^2)` noise, redrawn every ``period`` [s], to ``port``.

    Built from Drake's ``RandomSource`` (unit Gaussian), ``MatrixGain(diag σ)``
    and ``Adder``; the draw is seeded by the diagram's random context
    (``diagram.SetRandomContext(context, RandomGenerator(seed))``), so Monte
    Carlo runs are reproducible. ``sigma`` is a scalar or one value per
    element (in the port's units). Returns the noisy output port.
    """
    size = port.size()
    sigma = np.broadcast_to(np.asarray(sigma, float), (size,)).copy()
    check_vector("sigma", sigma, size)
    if np.any(sigma < 0):
        raise ValueError(f"sigma must be >= 0; found {sigma}")
    source = builder.AddSystem(
        RandomSource(RandomDistribution.kGaussian, size, check_positive("period", period))
    )
    gain = builder.AddSystem(MatrixGain(np.diag(sigma)))
    adder = builder.AddSystem(Adder(2, size))
    builder.Connect(source.get_output_port(), gain.get_input_port())
    builder.Connect(port, adder.get_input_port(0))
    builder.Connect(gain.get_output_port(), adder.get_input_port(1))
    return adder.get_output_port()


class Quantizer(LeafSystem):
    r"""Rounds a signal to a resolution: :math:`y = q\,\mathrm{round}(u / q)` (or floor).

    .. pydrake_system::

        name: Quantizer
        input_ports:
        - measurement
        output_ports:
        - quantized

    ``resolution`` q in the signal's units (e.g. 2π/ticks_per_rev rad for an
    encoder, with ``mode="floor"`` as a counter does). Non-finite inputs
    pass through unchanged (the consumer's own check sees them).
    """

    def __init__(self, size: int, resolution, *, mode: str = "round"):
        super().__init__()
        if mode not in ("round", "floor"):
            raise ValueError(f"unknown mode {mode!r}; valid: round, floor")
        self._q = np.broadcast_to(np.asarray(resolution, float), (size,)).copy()
        for value in self._q:
            check_positive("resolution", float(value))
        self._op = np.round if mode == "round" else np.floor
        self._in = self.DeclareVectorInputPort("measurement", size)
        self.DeclareVectorOutputPort("quantized", size, self._calc)

    def _calc(self, context, output):
        u = self._in.Eval(context)
        output.SetFromVector(np.where(np.isfinite(u), self._q * self._op(u / self._q), u))
