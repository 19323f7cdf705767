"""Scalar-generic numerics and parameter validation shared by every block.

The dynamics of every plant are written once with these helpers so that the
same function runs on

* a float state ``(n,)`` or a batch of float states ``(..., n)`` (numpy),
* an ``AutoDiffXd`` object array (``Linearize``, Drake's LQR / Kalman builders),
* a ``symbolic.Expression`` object array (SOS, ``ToSymbolic``).

``numpy`` ufuncs (``np.sin``, ``np.cos``, ``np.tan``...) already dispatch to the
Drake scalar types; only stacking and clipping need care.
"""

from __future__ import annotations

import numbers

import numpy as np
import pydrake.math as drake_math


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


def check_positive(name: str, value, *, allow_zero: bool = False, allow_inf: bool = False) -> float:
    """Return ``value`` as a float after checking it is > 0 (or >= 0), finite unless allowed."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number; found {type(value).__name__}")
    value = float(value)
    ok = value >= 0.0 if allow_zero else value > 0.0
    if not ((allow_inf or np.isfinite(value)) and not np.isnan(value) and ok):
        bound = ">= 0" if allow_zero else "> 0"
        finite = "" if allow_inf else "finite and "
        raise ValueError(f"{name} must be {finite}{bound}; found {value}")
    return value


def check_vector(name: str, value, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite 1-D float array, optionally of a given size."""
    array = np.asarray(value, dtype=float)
    if array.ndim != 1 or (size is not None and array.shape[0] != size):
        expected = f"({size},)" if size is not None else "(n,)"
        raise ValueError(f"{name} must have shape {expected}; found {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite; found {array}")
    return array


def check_batch(name: str, value, size: int) -> np.ndarray:
    """Return ``value`` as a float array of shape ``(size,)`` or ``(..., size)``."""
    array = np.asarray(value)
    if array.ndim == 0 or array.shape[-1] != size:
        raise ValueError(f"{name} must have shape ({size},) or (N, {size}); found {array.shape}")
    return array


def check_choice(name: str, value: str, choices) -> str:
    """Check ``value`` is one of ``choices``; the message lists the valid names."""
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; valid: {', '.join(choices)}")
    return value


def as_matrix(name: str, value, shape: tuple[int | None, int | None]) -> np.ndarray:
    """A finite 2-D float array with the expected shape (None: any size on that axis)."""
    array = np.atleast_2d(np.asarray(value, dtype=float))
    ok = array.ndim == 2 and all(
        e is None or e == f for e, f in zip(shape, array.shape, strict=True)
    )
    if not ok:
        expected = "(" + ", ".join("n" if e is None else str(e) for e in shape) + ")"
        raise ValueError(
            f"Incompatible dimensions of {name}; expected {expected} but found {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array


def state_space(A, B=None, C=None, D=None):
    """Validate and complete (A, B, C, D): missing B -> n×0, C -> identity, D -> zeros."""
    A = as_matrix("A", A, (None, None))
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square; found {A.shape}")
    B = np.zeros((n, 0)) if B is None else as_matrix("B", B, (n, None))
    C = np.eye(n) if C is None else as_matrix("C", C, (None, n))
    D = (
        np.zeros((C.shape[0], B.shape[1]))
        if D is None
        else as_matrix("D", D, (C.shape[0], B.shape[1]))
    )
    return A, B, C, D
