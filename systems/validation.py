"""Parameter validation: the one set of checks every layer uses (public API).

Each check returns the value converted (a float, a float array) or raises a
``ValueError`` / ``TypeError`` saying what was expected and what was found, in
python-control's words: "Incompatible dimensions of Q; expected (4, 4) but
found (3, 3)", "unknown planner 'rrtx'; valid: rrt, rrtconnect, ...".
"""

from __future__ import annotations

import numbers

import numpy as np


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
