"""Double integrator ẍ = u: the cart without friction."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelfirst.systems.numerics import stack
from modelfirst.systems.plants.base import Equilibrium, PlantModel


@dataclass(frozen=True)
class DoubleIntegrator(PlantModel):
    """``ẍ = u``. State ``(x [m], ẋ [m/s])``, input ``control`` = acceleration [m/s²]."""

    state_names = ("x", "x_dot")
    input_names = ("acceleration",)

    def dynamics(self, x, u):
        return stack(x[..., 1], u[..., 0])

    def origin(self) -> Equilibrium:
        return Equilibrium(np.zeros(2), np.zeros(1))
