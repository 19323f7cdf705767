"""A linear plant ẋ = A x + B u (or x[k+1] = A x + B u) with the plants' named ports."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelfirst.systems.plants.base import OutputSpec, PlantModel
from modelfirst.systems.validation import check_positive, state_space


@dataclass(frozen=True, eq=False)
class LinearPlant(PlantModel):
    """Linear (time-invariant) plant, continuous (``period=None``) or discrete.

    Input ``control`` (m), outputs ``state`` (n) and ``measurement`` = C x
    (C defaults to the identity). Used for the course's normalised models
    (θ̈ = θ + u) and for ZOH-discretised plants.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray | None = None
    period: float | None = None

    def __post_init__(self):
        A, B, C, _ = state_space(self.A, self.B, self.C)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)
        if self.period is not None:
            check_positive("period", self.period)

    @property
    def state_names(self):
        return tuple(f"x{i}" for i in range(self.A.shape[0]))

    @property
    def input_names(self):
        return tuple(f"u{i}" for i in range(self.B.shape[1]))

    def dynamics(self, x, u):
        return x @ self.A.T + u @ self.B.T

    def outputs(self):
        return (
            *super().outputs(),
            OutputSpec("measurement", self.C.shape[0], lambda x, u: x @ self.C.T),
        )
