"""Linearisation of any Drake System about an operating point, ports named."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import InputPortIndex, OutputPortIndex
from pydrake.systems.primitives import FirstOrderTaylorApproximation, Linearize

from modelfirst.systems.validation import check_positive, state_space


def check_period(period, name: str = "period") -> float | None:
    """``None`` (continuous time) or a finite period > 0 [s]; 0 or a negative period is an error."""
    return None if period is None else check_positive(name, period)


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
    x_name: str = "x0",
    u_name: str = "u0",
):
    r"""Linear model :math:`\dot{\delta x} = A\delta x + B\delta u` (and C, D) about (x0, u0).

    Ports are chosen by name (required when the system has several); other
    inputs are fixed at ``fixed_inputs[name]``. The state goes into the
    context, the input port is fixed at ``u0``. With ``equilibrium=True``
    Drake's ``Linearize`` checks that (x0, u0) is an equilibrium and refuses
    otherwise; ``equilibrium=False`` returns the first-order Taylor
    approximation (an ``AffineSystem`` with its offset terms) anywhere.
    Discrete-time systems give the discrete linearisation. ``x0`` must have
    one entry per state (all discrete groups, concatenated); ``x_name`` and
    ``u_name`` name the arguments in error messages.
    """
    context = system.CreateDefaultContext()
    x0 = np.asarray(x0, float).reshape(-1)
    groups = [
        context.get_discrete_state(i).size() for i in range(context.num_discrete_state_groups())
    ]
    size = context.num_continuous_states() or sum(groups)
    if x0.shape != (size,):
        label = system.get_name() or type(system).__name__
        raise ValueError(f"{x_name} must have shape ({size},) for {label}; found {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise ValueError(f"{x_name} must be finite; found {x0}")
    if context.num_continuous_states():
        context.SetContinuousState(x0)
    else:
        for i, part in enumerate(np.split(x0, np.cumsum(groups)[:-1]) if groups else []):
            context.SetDiscreteState(i, part)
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
            raise ValueError(f"{u_name} must have shape ({port.size()},); found {u0.shape}")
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
    """Eigenvalues of A, sorted by real part (or modulus), with ζ, ω_n and τ.

    ``period`` [s] (> 0) marks a discrete-time A; ``None`` is continuous time.
    """
    period = check_period(period)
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
    """Continuous: every Re λ < 0; discrete (``period`` > 0): every |z| < 1 (Theorem 1)."""
    period = check_period(period)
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


@dataclass(frozen=True)
class Staircase:
    r"""Orthogonal Kalman decomposition of (A, B) (the controllability staircase form).

    With the orthogonal ``T`` (:math:`T^\top T = I`)

    .. math:: T^\top A T = \begin{bmatrix}A_c & A_{12}\\ 0 & A_u\end{bmatrix},\qquad
              T^\top B = \begin{bmatrix}B_c\\ 0\end{bmatrix}

    :math:`(A_c, B_c)` is controllable (``rank`` states, the first ``rank``
    columns of T span the controllable subspace) and the ``n − rank``
    eigenvalues of :math:`A_u` are the uncontrollable modes. ``A`` and ``B``
    are the transformed matrices.
    """

    rank: int
    T: np.ndarray
    A: np.ndarray
    B: np.ndarray

    @property
    def uncontrollable_block(self) -> np.ndarray:
        """:math:`A_u`, ``(n − rank) × (n − rank)``."""
        return self.A[self.rank :, self.rank :]


def _norm(M) -> float:
    return float(np.linalg.norm(M)) if M.size else 0.0


def controllability_staircase(A, B, *, tol: float | None = None) -> Staircase:
    r"""Controllable subspace by the staircase algorithm (orthogonal transformations only).

    Repeated singular value decompositions of the sub-diagonal blocks, each
    with a rank decision at ``tol`` (default :math:`10\,n\max(n, m)\,\varepsilon\,\|A\|_F`,
    B being first scaled to the norm of A: controllability does not depend on
    the scale of B). Unlike a rank test of :math:`[A - \lambda I,\ B]` at each
    computed eigenvalue, this is backward stable: repeated and defective
    (Jordan) eigenvalues, in any orthogonal coordinates, are counted exactly
    ``n − rank`` times.

    References
    ----------
    P. Van Dooren, "The generalized eigenstructure problem in linear system
    theory", IEEE Trans. Automatic Control 26(1), 1981 (SLICOT ``TB01UD``).
    """
    A, B, _, _ = state_space(A, B)
    n, m = B.shape
    scale = _norm(A) or 1.0
    Bs = B * (scale / _norm(B)) if _norm(B) > 0 else B.copy()
    if tol is None:
        tol = 10.0 * n * max(n, m, 1) * np.finfo(float).eps * scale
    T, At = np.eye(n), A.copy()
    k, block = 0, Bs
    while k < n and block.size:
        U, s, _ = np.linalg.svd(block, full_matrices=True)
        r = int(np.sum(s > tol))
        if r == 0:
            break
        # Rotate the trailing coordinates k: so that the block's range comes first.
        At[k:, :] = U.T @ At[k:, :]
        At[:, k:] = At[:, k:] @ U
        T[:, k:] = T[:, k:] @ U
        block = At[k + r :, k : k + r]
        k += r
    return Staircase(k, T, T.T @ A @ T, T.T @ B)


def controllability_rank(A, B, *, tol: float | None = None) -> int:
    """Dimension of the controllable subspace (staircase; robust where rank(ctrb) is not)."""
    return controllability_staircase(A, B, tol=tol).rank


def observability_rank(A, C, *, tol: float | None = None) -> int:
    """Dimension of the observable subspace (dual staircase on (Aᵀ, Cᵀ))."""
    A, _, C, _ = state_space(A, C=C)
    return controllability_staircase(A.T, C.T, tol=tol).rank


def _sorted_modes(M) -> list[complex]:
    eig = np.linalg.eigvals(M) if M.size else np.zeros(0, complex)
    return [complex(z) for z in sorted(eig, key=lambda z: (z.real, z.imag))]


def uncontrollable_modes(A, B, *, tol: float | None = None) -> list[complex]:
    r"""Uncontrollable modes: eigenvalues λ with :math:`\operatorname{rank}[A - \lambda I,\ B] < n`.

    Computed as the eigenvalues of the uncontrollable block of the staircase
    form (:func:`controllability_staircase`), so there are exactly
    ``n − rank(ctrb)`` of them, with their multiplicity (PBH and Kalman agree),
    sorted by real part. The rank decisions are reliable in coordinates that
    are not too ill-conditioned (a change of coordinates of condition number κ
    blurs them by κε); ``tol`` overrides the default threshold.
    """
    return _sorted_modes(controllability_staircase(A, B, tol=tol).uncontrollable_block)


def unobservable_modes(A, C, *, tol: float | None = None) -> list[complex]:
    r"""Unobservable modes: λ with :math:`\operatorname{rank}[A - \lambda I;\ C] < n` (duality)."""
    A, _, C, _ = state_space(A, C=C)
    return uncontrollable_modes(A.T, C.T, tol=tol)


def _unstable(modes, period, scale):
    # A marginal mode computed a rounding error inside the stable region (an
    # uncontrollable integrator at −1e-17, a defective one at ±1e-8) is not stable:
    # modes within √ε·max(1, ‖A‖) of the boundary count as unstable.
    margin = np.sqrt(np.finfo(float).eps) * max(1.0, scale)
    if period is None:
        return [m for m in modes if m.real > -margin]
    return [m for m in modes if abs(m) > 1.0 - margin]


def is_stabilizable(A, B, period: float | None = None) -> bool:
    """Every uncontrollable mode is stable (Re λ < 0, or |λ| < 1 with a ``period``).

    Modes within √ε·max(1, ‖A‖) of the stability boundary count as unstable.
    """
    period = check_period(period)
    A, B, _, _ = state_space(A, B)
    return not _unstable(uncontrollable_modes(A, B), period, _norm(A))


def is_detectable(A, C, period: float | None = None) -> bool:
    """Every unobservable mode is stable (as :func:`is_stabilizable`, by duality)."""
    period = check_period(period)
    A, _, C, _ = state_space(A, C=C)
    return not _unstable(unobservable_modes(A, C), period, _norm(A))
