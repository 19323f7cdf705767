"""Scalar-generic numerics shared by every block (public: planners, analysis and hw use them).

The dynamics of every plant are written once with these helpers so that the
same function runs on

* a float state ``(n,)`` or a batch of float states ``(..., n)`` (numpy),
* an ``AutoDiffXd`` object array (``Linearize``, Drake's LQR / Kalman builders),
* a ``symbolic.Expression`` object array (SOS, ``ToSymbolic``).

``numpy`` ufuncs (``np.sin``, ``np.cos``, ``np.tan``...) already dispatch to the
Drake scalar types; only stacking and clipping need care.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pydrake.math as drake_math

if TYPE_CHECKING:
    from modelfirst.systems.plants.base import PlantModel


def stack(*columns):
    """Stack scalar-or-batch columns along the last axis, broadcasting constants.

    ``stack(x[..., 0], 1.0)`` gives shape ``(2,)`` for one state and ``(N, 2)``
    for a batch of ``N`` states, for float and Drake scalar types alike.
    """
    if all(np.ndim(c) == 0 for c in columns):  # one state: the hot path of a simulation
        return np.array([c.item() if isinstance(c, np.ndarray) else c for c in columns])
    arrays = np.broadcast_arrays(*[np.asarray(c) for c in columns])
    return np.stack(arrays, axis=-1)


def clip(value, low, high):
    """Elementwise saturation ``min(max(value, low), high)`` for any scalar type."""
    array = np.asarray(value)
    if array.dtype == object:
        out = np.vectorize(lambda v: drake_math.min(drake_math.max(v, low), high), otypes=[object])(
            array
        )
        return out[()] if out.ndim == 0 else out
    return np.clip(array, low, high)


def is_float_array(value) -> bool:
    """True when ``value`` holds plain floats (run-time checks apply only then)."""
    return np.asarray(value).dtype != object


def rk4_step(model: PlantModel, x, u, dt: float, substeps: int = 1):
    """One ZOH step of ``model``'s continuous dynamics by RK4 (any scalar type)."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = model.dynamics(x, u)
        k2 = model.dynamics(x + 0.5 * h * k1, u)
        k3 = model.dynamics(x + 0.5 * h * k2, u)
        k4 = model.dynamics(x + h * k3, u)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
