"""Linearisation of any Drake System about an operating point, ports named."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import InputPortIndex, OutputPortIndex
from pydrake.systems.primitives import FirstOrderTaylorApproximation, Linearize

from modelfirst.systems.validation import state_space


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
    u0=None,
    *,
    input_port: str | None = None,
    output_port: str | None = None,
    fixed_inputs: dict | None = None,
    equilibrium: bool = True,
):
    r"""Linear model :math:`\dot{\delta x} = A\delta x + B\delta u` (and C, D) about (x0, u0).

    Ports are chosen by name (required when the system has several); other
    inputs are fixed at ``fixed_inputs[name]``. The state goes into the
    context, the input port is fixed at ``u0``. With ``equilibrium=True``
    Drake's ``Linearize`` checks that (x0, u0) is an equilibrium and refuses
    otherwise; ``equilibrium=False`` returns the first-order Taylor
    approximation (an ``AffineSystem`` with its offset terms) anywhere.
    Discrete-time systems give the discrete linearisation.
    """
    context = system.CreateDefaultContext()
    x0 = np.asarray(x0, float)
    if context.num_continuous_states():
        context.SetContinuousState(x0)
    elif context.num_discrete_state_groups():
        context.SetDiscreteState(x0)
    fixed = dict(fixed_inputs or {})
    if input_port is None and system.num_input_ports() - len(fixed) == 1:
        input_port = next(
            system.get_input_port(i).get_name()
            for i in range(system.num_input_ports())
            if system.get_input_port(i).get_name() not in fixed
        )
    u_index = _port_index(system, "input", input_port) if system.num_input_ports() else None
    y_index = _port_index(system, "output", output_port)
    for name, value in fixed.items():
        system.get_input_port(_port_index(system, "input", name)).FixValue(
            context, np.asarray(value, float)
        )
    kwargs = {}
    if u_index is not None:
        port = system.get_input_port(u_index)
        u0 = np.zeros(port.size()) if u0 is None else np.asarray(u0, float).reshape(-1)
        if u0.shape != (port.size(),):
            raise ValueError(f"u0 must have shape ({port.size()},); found {u0.shape}")
        port.FixValue(context, u0)
        kwargs["input_port_index"] = InputPortIndex(u_index)
    if y_index is not None:
        kwargs["output_port_index"] = OutputPortIndex(y_index)
    if equilibrium:
        return Linearize(system, context, **kwargs)
    return FirstOrderTaylorApproximation(system, context, **kwargs)


# --- matrices -------------------------------------------------------------------------


def discretize(A, B, period: float, method: str = "zoh"):
    r"""Discretise :math:`\dot x = Ax + Bu` at ``period`` T [s] with a zero-order hold.

    ``method="zoh"`` (exact): :math:`A_d = e^{AT}`, :math:`B_d = \int_0^T e^{A\tau}d\tau\,B`,
    both from one matrix exponential of :math:`\begin{bmatrix}A & B\\0 & 0\end{bmatrix}T`.
    ``method="euler"``: :math:`A_d = I + AT`, :math:`B_d = BT` (valid for T ≪ time constants).
    The ZOH poles are :math:`z = e^{\lambda T}`.
    """
    from scipy.linalg import expm

    A, B, _, _ = state_space(A, B)
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"period must be finite and > 0; found {period}")
    n, m = B.shape
    if method == "euler":
        return np.eye(n) + A * period, B * period
    if method != "zoh":
        raise ValueError(f"unknown method {method!r}; valid: zoh, euler")
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = A, B
    exp = expm(block * period)
    return exp[:n, :n], exp[:n, n:]


# --- poles and stability --------------------------------------------------------------


@dataclass(frozen=True)
class Pole:
    """An eigenvalue with its continuous-time reading.

    For a discrete pole z at period T the equivalent s = ln(z)/T is used for
    damping, natural frequency [rad/s] and time constant [s].
    """

    value: complex
    damping: float
    natural_frequency: float
    time_constant: float

    def as_dict(self) -> dict:
        return {
            "re": self.value.real,
            "im": self.value.imag,
            "damping": self.damping,
            "natural_frequency": self.natural_frequency,
            "time_constant": self.time_constant,
        }


def poles(A, period: float | None = None) -> list[Pole]:
    """Eigenvalues of A, sorted by real part (or modulus), with ζ, ω_n and τ."""
    A, *_ = state_space(A)
    eigenvalues = np.linalg.eigvals(A)
    out = []
    for lam in sorted(eigenvalues, key=lambda z: (abs(z) if period else z.real, z.imag)):
        if period is not None and lam == 0:  # deadbeat: infinitely fast, no oscillation
            out.append(Pole(complex(lam), 1.0, np.inf, 0.0))
            continue
        s = complex(lam) if period is None else np.log(complex(lam)) / period
        wn = abs(s)
        damping = -s.real / wn if wn > 0 else np.nan  # a pole at the origin has no ζ
        tau = -1.0 / s.real if s.real < 0 else np.inf
        out.append(Pole(complex(lam), float(damping), float(wn), float(tau)))
    return out


def is_stable(A, period: float | None = None) -> bool:
    """Continuous: every Re λ < 0; discrete: every |z| < 1 (Theorem 1 of the course)."""
    A, *_ = state_space(A)
    eig = np.linalg.eigvals(A)
    return bool(np.all(np.abs(eig) < 1.0) if period else np.all(eig.real < 0.0))


# --- controllability and observability ---------------------------------------------------


def controllability_matrix(A, B) -> np.ndarray:
    """[B, AB, A²B, …, A^{n−1}B]."""
    A, B, _, _ = state_space(A, B)
    blocks = [B]
    for _ in range(A.shape[0] - 1):
        blocks.append(A @ blocks[-1])
    return np.hstack(blocks)


def observability_matrix(A, C) -> np.ndarray:
    """[C; CA; …; CA^{n−1}]."""
    A, _, C, _ = state_space(A, C=C)
    return controllability_matrix(A.T, C.T).T


def _rank_tol(M) -> float:
    return max(M.shape) * np.finfo(float).eps * max(1.0, np.linalg.norm(M, 2)) * 1e3


def uncontrollable_modes(A, B) -> list[complex]:
    r"""PBH test: eigenvalues λ with :math:`\operatorname{rank}[A - \lambda I,\ B] < n`."""
    A, B, _, _ = state_space(A, B)
    n = A.shape[0]
    modes = []
    for lam in np.linalg.eigvals(A):
        M = np.hstack([A - lam * np.eye(n), B])
        if np.linalg.matrix_rank(M, tol=_rank_tol(M)) < n:
            modes.append(complex(lam))
    return modes


def unobservable_modes(A, C) -> list[complex]:
    r"""PBH test: eigenvalues λ with :math:`\operatorname{rank}[A - \lambda I;\ C] < n`."""
    A, _, C, _ = state_space(A, C=C)
    return uncontrollable_modes(A.T, C.T)


def _unstable(modes, period):
    return [m for m in modes if (abs(m) >= 1.0 if period else m.real >= 0.0)]


def is_stabilizable(A, B, period: float | None = None) -> bool:
    """Every uncontrollable mode is stable."""
    return not _unstable(uncontrollable_modes(A, B), period)


def is_detectable(A, C, period: float | None = None) -> bool:
    """Every unobservable mode is stable."""
    return not _unstable(unobservable_modes(A, C), period)
