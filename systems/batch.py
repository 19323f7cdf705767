r"""Batch closed-loop simulation: thousands of initial states through one feedback law.

:func:`simulate_batch` integrates :math:`\dot x = f(x, u)` with :math:`u` from a feedback
law, for a batch of initial states ``x0`` ``(B, n)``, by fixed-step RK4 at ``dt``: the law
is evaluated at every RK4 stage (a continuous law, whose own state, if any, is integrated
with the plant's), or sampled every ``period`` seconds and held (a discrete law: a
zero-order hold). The laws are the batch forms of the Drake blocks, with the same numbers:

* :class:`StateFeedbackLaw` — :class:`~modelfirst.systems.controllers.StateFeedback`,
  :math:`u = \mathrm{clip}(u_{op} - K(x - x_{op}), u_{min}, u_{max})`;
* :class:`PidLaw` — :class:`~modelfirst.systems.controllers.Pid` (continuous, with its
  anti-windup and derivative filter) or
  :class:`~modelfirst.systems.controllers.DiscretePid` (sampled) on one output
  :math:`y = c\,x`.

Compiled where it pays: the model's dynamics are turned into Python source once
(:func:`compile_dynamics`: ``model.dynamics`` evaluated on ``pydrake.symbolic``
variables, then each node of the expression written with ``math`` functions, ``min`` /
``max`` for saturations and common subexpressions shared) and compiled with
``numba.njit``, so every model gets a compiled RK4 without a hand-written kernel. The
kernel advances 256 states side by side (the loops over them vectorise) in threads that
release the GIL; each state's arithmetic is the same whatever the thread count. ``sin``
and ``cos`` use a branch-free fdlibm kernel (within 2 ulp of libm) so that they vectorise
too; a state whose trigonometric arguments leave :data:`TRIG_LIMIT` is simulated again
with libm's.

A state that blows up (a non-finite value, or beyond ``bound``) stops there and is
flagged (:class:`BatchStatus`); the others run on.

Example
-------
>>> import numpy as np
>>> from modelfirst.systems.batch import StateFeedbackLaw, simulate_batch
>>> from modelfirst.systems.plants import Pendulum
>>> law = StateFeedbackLaw([[30.0, 8.0]], x_op=[np.pi, 0.0], u_min=-5.0, u_max=5.0)
>>> x0 = np.column_stack([np.linspace(2.8, 3.4, 5), np.zeros(5)])
>>> result = simulate_batch(Pendulum(), law, x0, duration=5.0, dt=1e-3)
>>> bool(result.converged([np.pi, 0.0], 1e-3).all())
True
"""

from __future__ import annotations

import enum
import math
import numbers
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import pydrake.symbolic as sym
from numba import njit

from modelfirst.systems.controllers.pid import DiscretePid, Pid, PidConfig
from modelfirst.systems.controllers.state_feedback import StateFeedback
from modelfirst.systems.plants.base import PlantModel, symbolic_dynamics
from modelfirst.systems.validation import as_matrix, check_batch, check_positive, check_vector

LANES = 256  # states advanced side by side by one call of the kernel (vectorised loops)
TRIG_LIMIT = 2.0**19 * (math.pi / 2.0)
"""|argument| up to which the compiled sin / cos reduce exactly (fdlibm's medium range)."""
TWO_PI = 2.0 * math.pi

_JIT = {"nogil": True, "error_model": "numpy"}  # no Python exceptions: 1/0 is inf


class BatchStatus(enum.IntEnum):
    """Why a state of a batch stopped (``BatchResult.status``)."""

    OK = 0  # ran to the end
    NON_FINITE = 1  # a state entry became NaN or inf
    OUT_OF_BOUND = 2  # a plant state entry went beyond ``bound``


# --------------------------------------------------------------------------------------
# sin and cos that vectorise: fdlibm's reduction by π/2 (33 + 33 + 53 bits) and kernels.

_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21
_S = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_C = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)


@njit(inline="always", cache=True, **_JIT)
def _sincos(x):
    """(sin x, cos x) within 2 ulp for |x| ≤ TRIG_LIMIT, branch-free (NaN for inf / NaN)."""
    k = np.rint(x * _INV_PIO2)
    t = x - k * _PIO2_1
    w = k * _PIO2_2
    r = t - w
    w = k * _PIO2_2T - ((t - r) - w)
    y = r - w  # x - k π/2, |y| ≤ π/4
    z = y * y
    v = z * y
    s = y + v * (_S[0] + z * (_S[1] + z * (_S[2] + z * (_S[3] + z * (_S[4] + z * _S[5])))))
    q = z * (_C[0] + z * (_C[1] + z * (_C[2] + z * (_C[3] + z * (_C[4] + z * _C[5])))))
    hz = 0.5 * z
    one_minus = 1.0 - hz
    c = one_minus + (((1.0 - one_minus) - hz) + z * q)
    quadrant = k - 4.0 * np.floor(0.25 * k)
    odd = (quadrant == 1.0) | (quadrant == 3.0)
    sine = c if odd else s
    cosine = s if odd else c
    sine = -sine if quadrant >= 2.0 else sine
    cosine = -cosine if (quadrant == 1.0) | (quadrant == 2.0) else cosine
    return sine, cosine


# --------------------------------------------------------------------------------------
# Code generation: a Drake expression tree -> straight-line Python over scalars.

_K = sym.ExpressionKind
_F = sym.FormulaKind
_UNARY = {
    _K.Abs: "abs",
    _K.Exp: "math.exp",
    _K.Log: "math.log",
    _K.Sqrt: "math.sqrt",
    _K.Tan: "math.tan",
    _K.Asin: "math.asin",
    _K.Acos: "math.acos",
    _K.Atan: "math.atan",
    _K.Sinh: "math.sinh",
    _K.Cosh: "math.cosh",
    _K.Tanh: "math.tanh",
    _K.Ceil: "np.ceil",
    _K.Floor: "np.floor",
}
_BINARY = {_K.Atan2: "math.atan2", _K.Min: "min", _K.Max: "max"}
_RELATIONS = {_F.Eq: "==", _F.Neq: "!=", _F.Lt: "<", _F.Leq: "<=", _F.Gt: ">", _F.Geq: ">="}


def _literal(value: float) -> str:
    if math.isnan(value):
        return "math.nan"
    if math.isinf(value):
        return "math.inf" if value > 0 else "(-math.inf)"
    return repr(float(value))


class _Writer:
    """Writes expressions as assignments to temporaries, one per distinct node."""

    def __init__(self, names: dict[int, str], fast: bool):
        self.names, self.fast = names, fast
        self.lines: list[str] = []
        self.memo: dict[str, str] = {}
        self.trig: dict[str, tuple[str, str]] = {}

    def temp(self, code: str) -> str:
        if code not in self.memo:
            self.memo[code] = f"t{len(self.memo)}"
            self.lines.append(f"{self.memo[code]} = {code}")
        return self.memo[code]

    def term(self, value) -> str:
        return self.expression(value) if isinstance(value, sym.Expression) else _literal(value)

    def sincos(self, argument: str) -> tuple[str, str]:
        if argument not in self.trig:
            k = len(self.trig)
            names = (f"s{k}", f"c{k}")
            self.trig[argument] = names
            if self.fast:
                self.lines.append(f"{names[0]}, {names[1]} = _sincos({argument})")
                self.lines.append(f"big = max(big, abs({argument}))")
            else:
                self.lines.append(f"{names[0]} = math.sin({argument})")
                self.lines.append(f"{names[1]} = math.cos({argument})")
        return self.trig[argument]

    def expression(self, e) -> str:
        kind = e.get_kind()
        if kind == _K.Constant:
            return _literal(e.Evaluate())
        if kind == _K.NaN:
            return "math.nan"
        _, args = e.Unapply()
        if kind == _K.Var:
            variable = args[0]
            if variable.get_id() not in self.names:
                raise ValueError(f"the dynamics use an unknown variable {variable}")
            return self.names[variable.get_id()]
        if kind in (_K.Sin, _K.Cos):
            sine, cosine = self.sincos(self.term(args[0]))
            return sine if kind == _K.Sin else cosine
        if kind == _K.Add:
            code = " + ".join(self.term(a) for a in args)
        elif kind == _K.Mul:
            code = " * ".join(self.term(a) for a in args)
        elif kind == _K.Div:
            code = f"{self.term(args[0])} / {self.term(args[1])}"
        elif kind == _K.Pow:
            code = self.power(args[0], args[1])
        elif kind in _UNARY:
            code = f"{_UNARY[kind]}({self.term(args[0])})"
        elif kind in _BINARY:
            code = f"{_BINARY[kind]}({self.term(args[0])}, {self.term(args[1])})"
        elif kind == _K.IfThenElse:
            cond = self.formula(args[0])
            code = f"{self.term(args[1])} if {cond} else {self.term(args[2])}"
        else:
            raise ValueError(f"cannot compile the symbolic function {kind.name} in {e}")
        return self.temp(code)

    def power(self, base, exponent) -> str:
        b = self.term(base)
        if exponent.get_kind() == _K.Constant:
            p = exponent.Evaluate()
            special = {2.0: f"{b} * {b}", 0.5: f"math.sqrt({b})", -1.0: f"1.0 / {b}"}
            if p in special:
                return special[p]
        return f"{b} ** {self.term(exponent)}"

    def formula(self, f) -> str:
        kind = f.get_kind()
        if kind == _F.True_:
            return "True"
        if kind == _F.False_:
            return "False"
        _, args = f.Unapply()
        if kind in _RELATIONS:
            return f"({self.term(args[0])} {_RELATIONS[kind]} {self.term(args[1])})"
        if kind in (_F.And, _F.Or):
            joint = " & " if kind == _F.And else " | "
            return "(" + joint.join(self.formula(a) for a in args) + ")"
        if kind == _F.Not:
            return f"(not {self.formula(args[0])})"
        if kind == _F.Isnan:
            return f"math.isnan({self.term(args[0])})"
        raise ValueError(f"cannot compile the symbolic formula {kind.name} in {f}")


def dynamics_source(model: PlantModel, *, fast_trig: bool = True) -> str:
    """Python source of ``dynamics(X, U, out, wide)``: ``model.dynamics`` for the
    columns of ``X`` ``(n, L)`` and ``U`` ``(m, L)`` into ``out[:n]``.

    ``fast_trig``: sin / cos by the module's branch-free (vectorising) fdlibm kernel, and
    ``wide[b]`` raised to the largest |argument| met (compare with :data:`TRIG_LIMIT`);
    otherwise libm's, and ``wide`` untouched. Raises ``ValueError`` when the dynamics are
    not symbolic or use a function that has no compiled form.
    """
    x, u, f = symbolic_dynamics(model)
    names = {v.get_id(): f"x{i}" for i, v in enumerate(x)}
    names |= {v.get_id(): f"u{j}" for j, v in enumerate(u)}
    writer = _Writer(names, fast_trig)
    results = [writer.expression(e) for e in f]
    body = [f"x{i} = X[{i}, b]" for i in range(x.size)]
    body += [f"u{j} = U[{j}, b]" for j in range(u.size)]
    body += ["big = 0.0"] * fast_trig + writer.lines
    body += [f"out[{i}, b] = {code}" for i, code in enumerate(results)]
    body += ["wide[b] = max(wide[b], big)"] * fast_trig
    lines = ["def dynamics(X, U, out, wide):", "    for b in range(X.shape[1]):"]
    return "\n".join(lines + [f"        {line}" for line in body]) + "\n"


_COMPILED: dict[str, object] = {}


def _compile(source: str):
    """The njit function of ``source`` (compiled once per distinct source)."""
    if source not in _COMPILED:
        namespace = {"math": math, "np": np, "_sincos": _sincos}
        exec(compile(source, "<modelfirst dynamics>", "exec"), namespace)
        _COMPILED[source] = njit(**_JIT)(namespace["dynamics"])
    return _COMPILED[source]


class CompiledDynamics:
    """``model.dynamics`` compiled by numba (see :func:`dynamics_source`).

    ``CompiledDynamics(model)(x, u)`` equals ``model.f(x, u)`` (to rounding): ``x``
    ``(n,)`` or ``(B, n)``, ``u`` ``(m,)`` or ``(B, m)`` of the same leading shape.
    ``fast`` and ``exact`` are the two compiled kernels (fdlibm-style or libm sin / cos),
    ``source`` the fast one's code. Compiled kernels are shared by every model with the
    same generated source.
    """

    def __init__(self, model: PlantModel):
        if not isinstance(model, PlantModel):
            raise TypeError(f"model must be a PlantModel; found {type(model).__name__}")
        self.model = model
        self.source = dynamics_source(model)
        self._exact_source = dynamics_source(model, fast_trig=False)
        self.fast = _compile(self.source)

    @property
    def exact(self):
        return _compile(self._exact_source)

    def __call__(self, x, u) -> np.ndarray:
        model = self.model
        x = check_batch("x", np.asarray(x, float), model.num_states)
        u = check_batch("u", np.asarray(u, float), model.num_inputs)
        if x.shape[:-1] != u.shape[:-1]:
            raise ValueError(f"x and u need the same leading shape; found {x.shape}, {u.shape}")
        X = np.ascontiguousarray(x.reshape(-1, model.num_states).T)
        U = np.ascontiguousarray(u.reshape(-1, model.num_inputs).T)
        out, wide = np.empty_like(X), np.zeros(X.shape[1])
        self.fast(X, U, out, wide)
        far = (wide > TRIG_LIMIT) & np.isfinite(wide)
        if far.any():
            redo = np.empty((model.num_states, int(far.sum())))
            self.exact(np.ascontiguousarray(X[:, far]), np.ascontiguousarray(U[:, far]), redo, wide)
            out[:, far] = redo
        return out.T.reshape(x.shape)


def compile_dynamics(model: PlantModel) -> CompiledDynamics:
    """:class:`CompiledDynamics` of ``model`` (the first call for a model compiles)."""
    return CompiledDynamics(model)


# --------------------------------------------------------------------------------------
# Laws. A law class gives ``continuous_states`` and ``discrete_states`` (its own state
# sizes), ``check(model)``, ``parameters(model)`` (a float vector p) and ``kernels``: the
# njit lane kernels output(p, S, n, Zd, U), rate(p, S, n, Zd, U, D) and
# update(p, S, n, Zd, Zn) over columns of states. S (N, L) holds the plant state (rows
# < n) and the law's continuous state (rows >= n), Zd (nd, L) its discrete state; U
# (m, L) receives the input, D the derivatives of the law's rows, Zn its next discrete
# state (computed from the state before the sample, as Drake's discrete updates are).


@njit(cache=True, **_JIT)
def _no_rate(p, S, n, Zd, U, D):
    return


@njit(cache=True, **_JIT)
def _no_update(p, S, n, Zd, Zn):
    return


@njit(cache=True, **_JIT)
def _feedback_output(p, S, n, Zd, U):
    m, lanes = U.shape  # p = [K (row-major), x_op, u_op, u_min, u_max, wrap flags]
    x_op = m * n
    u_op = x_op + n
    low = u_op + m
    high = low + m
    wrap = high + m
    for i in range(m):
        for b in range(lanes):
            U[i, b] = p[u_op + i]
        for j in range(n):
            gain, origin = p[i * n + j], p[x_op + j]
            if p[wrap + j] != 0.0:
                for b in range(lanes):
                    d = S[j, b] - origin
                    U[i, b] -= gain * (d - TWO_PI * np.rint(d / TWO_PI))
            else:
                for b in range(lanes):
                    U[i, b] -= gain * (S[j, b] - origin)
        lo, hi = p[low + i], p[high + i]
        for b in range(lanes):
            U[i, b] = min(max(U[i, b], lo), hi)


@dataclass(frozen=True, eq=False)
class StateFeedbackLaw:
    r"""Saturated state feedback, the batch form of
    :class:`~modelfirst.systems.controllers.StateFeedback`.

    .. math:: u = \mathrm{clip}\big(u_{op} - K (x - x_{op}),\ u_{min},\ u_{max}\big)

    Parameters
    ----------
    K : array (m, n)
        Gain [input units per state unit] (``modelfirst.analysis.design.lqr``...).
    x_op, u_op : array (n,), (m,)
        Operating point (default zeros).
    u_min, u_max : float or array (m,)
        Input bounds (default ∓inf), ``u_min < u_max``.
    wrap : tuple of int
        State indices compared modulo 2π (angles: θ = −π is the target θ = π), as the
        block does.
    period : float or None
        None: the law acts continuously (at every RK4 stage). A period [s] (a multiple of
        the simulation step): the state is sampled every ``period`` from t = 0 and ``u``
        held in between (Drake: ``ZeroOrderHold(period)`` on the state before the block).
    """

    K: np.ndarray
    x_op: np.ndarray | None = None
    u_op: np.ndarray | None = None
    u_min: float | np.ndarray = -np.inf
    u_max: float | np.ndarray = np.inf
    wrap: tuple[int, ...] = ()
    period: float | None = None

    def __post_init__(self):
        K = as_matrix("K", self.K, (None, None))
        m, n = K.shape
        x_op = np.zeros(n) if self.x_op is None else check_vector("x_op", self.x_op, n)
        u_op = np.zeros(m) if self.u_op is None else check_vector("u_op", self.u_op, m)
        low, high = (
            _bounds(name, v, m) for name, v in (("u_min", self.u_min), ("u_max", self.u_max))
        )
        if not np.all(low < high):
            raise ValueError(f"u_min must be < u_max; found {low} and {high}")
        wrap = tuple(int(i) for i in self.wrap)
        if any(not 0 <= i < n for i in wrap):
            raise ValueError(f"wrap indices must be in [0, {n}); found {wrap}")
        for name, value in (
            ("K", K),
            ("x_op", x_op),
            ("u_op", u_op),
            ("u_min", low),
            ("u_max", high),
            ("wrap", wrap),
        ):
            object.__setattr__(self, name, value)
        _check_period(self.period)

    @classmethod
    def from_block(cls, block, *, period: float | None = None) -> StateFeedbackLaw:
        """The law of a :class:`~modelfirst.systems.controllers.StateFeedback` block
        (``K``, ``x_ref``, ``u_ref``, ``±u_max``, ``wrap``), sampled every ``period``."""
        if not isinstance(block, StateFeedback):
            raise TypeError(f"block must be a StateFeedback; found {type(block).__name__}")
        return cls(block.K, block.x_ref, block.u_ref, -block.u_max, block.u_max, block.wrap, period)

    continuous_states = 0
    discrete_states = 0
    kernels = (_feedback_output, _no_rate, _no_update)

    def check(self, model: PlantModel) -> None:
        expected = (model.num_inputs, model.num_states)
        if self.K.shape != expected:
            raise ValueError(
                f"Incompatible dimensions of K for {type(model).__name__}; expected {expected} "
                f"but found {self.K.shape}"
            )

    def parameters(self, model: PlantModel) -> np.ndarray:
        wrap = np.zeros(model.num_states)
        wrap[list(self.wrap)] = 1.0
        return np.concatenate([self.K.ravel(), self.x_op, self.u_op, self.u_min, self.u_max, wrap])


def _bounds(name, value, m) -> np.ndarray:
    array = (
        np.broadcast_to(np.asarray(value, float), (m,))
        if np.ndim(value) == 0
        else np.asarray(value, float)
    )
    if array.shape != (m,) or np.any(np.isnan(array)):
        raise ValueError(
            f"{name} must be a number or have shape ({m},) without NaN; found {value!r}"
        )
    return array.copy()


def _check_period(period) -> None:
    if period is not None:
        check_positive("period", period)


_AW = {"none": 0.0, "clamping": 1.0, "back-calculation": 2.0}


@njit(inline="always", cache=True, **_JIT)
def _clip(value, low, high):
    return min(max(value, low), high)


@njit(inline="always", cache=True, **_JIT)
def _integral_rate(p, e, u_unsat, u):
    """pid.integral_rate: d/dt ∫e dt with the configured anti-windup."""
    ki, u_min, u_max, mode, kb, band = p[1], p[3], p[4], p[5], p[6], p[7]
    if mode == 2.0 and ki != 0.0:
        return e + kb * (u - u_unsat) / ki
    if mode == 1.0:
        if e * ki > 0.0:
            return e * (1.0 - _clip((u_unsat - u_max) / band, 0.0, 1.0))
        if e * ki < 0.0:
            return e * (1.0 - _clip((u_min - u_unsat) / band, 0.0, 1.0))
    return e


_PID_C = 13  # index of c in the PID parameters (see PidLaw.parameters)


@njit(inline="always", cache=True, **_JIT)
def _measure(p, S, n, b):
    y = 0.0
    for j in range(n):
        y += p[_PID_C + j] * S[j, b]
    return y


@njit(inline="always", cache=True, **_JIT)
def _pid_terms(p, S, n, b):
    """Continuous Pid: (error, u_unsat, u, derivative) from the plant and PID states."""
    kp, ki, kd, u_min, u_max, on_error, tf, r = p[0], p[1], p[2], p[3], p[4], p[8], p[9], p[11]
    y = _measure(p, S, n, b)
    e = r - y
    row = n
    integral = 0.0
    if ki != 0.0:
        integral = S[row, b]
        row += 1
    derivative = 0.0
    if kd != 0.0:
        signal = e if on_error != 0.0 else -y
        derivative = (signal - S[row, b]) / tf
    u_unsat = kp * e + ki * integral + kd * derivative
    return e, u_unsat, _clip(u_unsat, u_min, u_max), derivative


@njit(inline="always", cache=True, **_JIT)
def _pid_sample(p, S, n, Zd, b):
    """DiscretePid._step: (u, next I, next D, signal) at a sample."""
    kp, ki, kd, u_min, u_max, mode, on_error, tf, limit, r, period = (
        p[0],
        p[1],
        p[2],
        p[3],
        p[4],
        p[5],
        p[8],
        p[9],
        p[10],
        p[11],
        p[12],
    )
    y = _measure(p, S, n, b)
    e = r - y
    row = 1 if ki != 0.0 else 0
    derivative, signal = 0.0, 0.0
    if kd != 0.0:
        signal = e if on_error != 0.0 else -y
        raw = (signal - Zd[row + 1, b]) / period if Zd[row + 2, b] > 0.5 else 0.0 * signal
        alpha = tf / (tf + period)
        derivative = alpha * Zd[row, b] + (1.0 - alpha) * raw
    integral = 0.0
    if ki != 0.0:
        integral = _clip(Zd[0, b] + period * e, -limit, limit)
    u_unsat = kp * e + ki * integral + kd * derivative
    u = _clip(u_unsat, u_min, u_max)
    if ki != 0.0 and mode != 0.0:
        rate = _integral_rate(p, e, u_unsat, u)
        integral = _clip(Zd[0, b] + period * rate, -limit, limit)
        u_unsat = kp * e + ki * integral + kd * derivative
        u = _clip(u_unsat, u_min, u_max)
    return u, integral, derivative, signal


@njit(cache=True, **_JIT)
def _pid_output(p, S, n, Zd, U):
    for b in range(U.shape[1]):
        if p[12] == 0.0:
            U[0, b] = _pid_terms(p, S, n, b)[2]
        else:
            U[0, b] = _pid_sample(p, S, n, Zd, b)[0]


@njit(cache=True, **_JIT)
def _pid_rate(p, S, n, Zd, U, D):
    for b in range(U.shape[1]):
        e, u_unsat, u, derivative = _pid_terms(p, S, n, b)
        row = n
        if p[1] != 0.0:
            D[row, b] = _integral_rate(p, e, u_unsat, u)
            row += 1
        if p[2] != 0.0:
            D[row, b] = derivative


@njit(cache=True, **_JIT)
def _pid_update(p, S, n, Zd, Zn):
    for b in range(Zd.shape[1]):
        _, integral, derivative, signal = _pid_sample(p, S, n, Zd, b)
        row = 0
        if p[1] != 0.0:
            Zn[0, b] = integral
            row = 1
        if p[2] != 0.0:
            Zn[row, b] = derivative
            Zn[row + 1, b] = signal
            Zn[row + 2, b] = 1.0


@dataclass(frozen=True, eq=False)
class PidLaw:
    r"""PID on one output :math:`y = c\,x` driving a single-input plant: the batch form
    of :class:`~modelfirst.systems.controllers.Pid` (``period=None``) or of
    :class:`~modelfirst.systems.controllers.DiscretePid` followed by a
    ``ZeroOrderHold(period)`` on its output (``period`` set).

    The laws, anti-windup (clamping with its band, back-calculation), derivative filter
    and integral limit are the blocks' (:class:`~modelfirst.systems.controllers.PidConfig`;
    like the block, the continuous ``Pid`` does not apply ``integral_limit``). The PID
    state starts at the blocks' defaults (zero; a discrete derivative "not started").

    Parameters
    ----------
    config : PidConfig
    output : int or array (n,)
        The measured state index, or the row ``c`` of :math:`y = c\,x`.
    reference : float
        Constant reference ``r`` (output units).
    period : float or None
        None: continuous ``Pid``, its states (∫e dt, the filter) integrated with the plant
        by the same RK4. A period [s] (a multiple of the simulation step): ``DiscretePid``
        sampled every ``period`` from t = 0, ``u_k`` held until the next sample.
    """

    config: PidConfig
    output: int | np.ndarray = 0
    reference: float = 0.0
    period: float | None = None

    def __post_init__(self):
        if not isinstance(self.config, PidConfig):
            raise TypeError(f"config must be a PidConfig; found {type(self.config).__name__}")
        if isinstance(self.reference, bool) or not isinstance(self.reference, numbers.Real):
            raise TypeError(
                f"reference must be a real number; found {type(self.reference).__name__}"
            )
        if not math.isfinite(self.reference):
            raise ValueError(f"reference must be finite; found {self.reference}")
        if isinstance(self.output, bool) or not isinstance(self.output, numbers.Integral):
            object.__setattr__(self, "output", check_vector("output", self.output))
        _check_period(self.period)

    @classmethod
    def from_block(cls, block, output, reference: float = 0.0) -> PidLaw:
        """The law of a :class:`~modelfirst.systems.controllers.Pid` (continuous) or
        :class:`~modelfirst.systems.controllers.DiscretePid` (its ``period``) block."""
        if isinstance(block, DiscretePid):
            return cls(block.config, output, reference, block.period)
        if isinstance(block, Pid):
            return cls(block.config, output, reference)
        raise TypeError(f"block must be a Pid or a DiscretePid; found {type(block).__name__}")

    kernels = (_pid_output, _pid_rate, _pid_update)

    @property
    def continuous_states(self) -> int:
        return 0 if self.period is not None else (self.config.ki != 0) + (self.config.kd != 0)

    @property
    def discrete_states(self) -> int:
        return 0 if self.period is None else (self.config.ki != 0) + 3 * (self.config.kd != 0)

    def row(self, n: int) -> np.ndarray:
        """``c`` ``(n,)`` of :math:`y = c\\,x`."""
        if isinstance(self.output, numbers.Integral):
            row = np.zeros(n)
            row[self.output] = 1.0
            return row
        return self.output

    def check(self, model: PlantModel) -> None:
        name, n = type(model).__name__, model.num_states
        if model.num_inputs != 1:
            raise ValueError(f"a PID drives one input; {name} has {model.num_inputs}")
        if isinstance(self.output, numbers.Integral):
            if not 0 <= self.output < n:
                raise ValueError(f"output must be a state index in [0, {n}); found {self.output}")
        elif self.output.shape != (n,):
            raise ValueError(f"output must have shape ({n},) for {name}; found {self.output.shape}")

    def parameters(self, model: PlantModel) -> np.ndarray:
        c = self.config
        head = [c.kp, c.ki, c.kd, c.u_min, c.u_max, _AW[c.anti_windup], c.back_calculation_gain]
        head += [c.clamping_band, float(c.derivative_on == "error"), c.derivative_filter]
        head += [c.integral_limit, float(self.reference), self.period or 0.0]
        return np.concatenate([head, self.row(model.num_states)])


# --------------------------------------------------------------------------------------
# The closed-loop kernel.


def _make_kernel(dynamics, output, rate, update):
    @njit(**_JIT)
    def stage(p, P, n, Zd, U, held, sampled, D, wide):
        if sampled:
            dynamics(P, held, D, wide)
        else:
            output(p, P, n, Zd, U)
            dynamics(P, U, D, wide)
            rate(p, P, n, Zd, U, D)

    @njit(**_JIT)
    def run(S, Zd, n, m, steps, h, ratio, stride, bound, p, status, t_final, trajectory, far):
        N, lanes = S.shape
        sampled = ratio > 0
        k1, k2 = np.zeros((N, lanes)), np.zeros((N, lanes))
        k3, k4 = np.zeros((N, lanes)), np.zeros((N, lanes))
        P = np.empty((N, lanes))
        U, held = np.zeros((m, lanes)), np.zeros((m, lanes))
        Zn = Zd.copy()
        wide = np.zeros(lanes)
        live = np.zeros(lanes, dtype=np.bool_)
        non_finite, beyond = np.zeros(lanes, dtype=np.bool_), np.zeros(lanes, dtype=np.bool_)
        alive = 0
        for b in range(lanes):
            if status[b] == 0:
                alive += 1
        for k in range(steps):
            if alive == 0:
                break
            if sampled and k % ratio == 0:
                output(p, S, n, Zd, held)
                update(p, S, n, Zd, Zn)
                for i in range(Zd.shape[0]):
                    for b in range(lanes):
                        if status[b] == 0:
                            Zd[i, b] = Zn[i, b]
            stage(p, S, n, Zd, U, held, sampled, k1, wide)
            for i in range(N):
                for b in range(lanes):
                    P[i, b] = S[i, b] + 0.5 * h * k1[i, b]
            stage(p, P, n, Zd, U, held, sampled, k2, wide)
            for i in range(N):
                for b in range(lanes):
                    P[i, b] = S[i, b] + 0.5 * h * k2[i, b]
            stage(p, P, n, Zd, U, held, sampled, k3, wide)
            for i in range(N):
                for b in range(lanes):
                    P[i, b] = S[i, b] + h * k3[i, b]
            stage(p, P, n, Zd, U, held, sampled, k4, wide)
            for i in range(N):
                for b in range(lanes):
                    P[i, b] = S[i, b] + h / 6.0 * (
                        k1[i, b] + 2.0 * k2[i, b] + 2.0 * k3[i, b] + k4[i, b]
                    )
            # Vectorised: move the live lanes on, note which ones failed a check.
            for b in range(lanes):
                live[b] = status[b] == 0
                non_finite[b] = False
                beyond[b] = False
            for i in range(N):
                limit = bound[i] if i < n else math.inf
                for b in range(lanes):
                    value = P[i, b]
                    S[i, b] = value if live[b] else S[i, b]
                    size = abs(value)
                    non_finite[b] |= not size < math.inf
                    beyond[b] |= size > limit
            failed = 0
            for b in range(lanes):
                far[b] |= live[b] & (wide[b] > TRIG_LIMIT) & (wide[b] < math.inf)
                wide[b] = 0.0
                failed += live[b] & (non_finite[b] | beyond[b])
            if failed:  # rare: stop the lanes that failed
                for b in range(lanes):
                    if live[b] and (non_finite[b] or beyond[b]):
                        status[b] = (
                            BatchStatus.NON_FINITE if non_finite[b] else BatchStatus.OUT_OF_BOUND
                        )
                        t_final[b] = (k + 1) * h
                        live[b] = False
                        alive -= 1
            if stride > 0 and (k + 1) % stride == 0:
                sample = (k + 1) // stride
                for b in range(lanes):  # lanes outer: vectorised, this masked store segfaulted
                    if live[b]:
                        for i in range(n):
                            trajectory[sample, i, b] = S[i, b]

    return run


_KERNELS: dict[tuple, object] = {}


def _kernel(dynamics, law):
    key = (dynamics, law.kernels)
    if key not in _KERNELS:
        _KERNELS[key] = _make_kernel(dynamics, *law.kernels)
    return _KERNELS[key]


# --------------------------------------------------------------------------------------
# The public entry point.


@dataclass(frozen=True, eq=False)
class BatchResult:
    """What :func:`simulate_batch` returns (``B`` states, ``n`` plant states).

    Attributes
    ----------
    x : array (B, n)
        Final plant states; for a stopped state, the first state that failed the checks.
    controller_state : array (B, q)
        The law's final state (continuous then discrete entries; ``q = 0`` for a static
        law): a continuous PID's (∫e dt, filter), a discrete PID's (I, D, d_prev, started)
        (each part only when its gain is non-zero).
    status : array (B,) of int
        :class:`BatchStatus` codes.
    t_final : array (B,)
        Time [s] each state reached: ``duration``, or when it stopped.
    t : array (K,) or None
        Sample times [s] of ``trajectory`` (every ``record_every`` steps, from 0).
    trajectory : array (B, K, n) or None
        Plant states at ``t``; NaN after a state stopped.
    """

    x: np.ndarray
    controller_state: np.ndarray
    status: np.ndarray
    t_final: np.ndarray
    t: np.ndarray | None = None
    trajectory: np.ndarray | None = None

    @property
    def ok(self) -> np.ndarray:
        """(B,) True where the state ran to the end (``BatchStatus.OK``)."""
        return self.status == BatchStatus.OK

    def converged(self, x_op, tol, *, wrap=()) -> np.ndarray:
        """(B,) True where the state ran to the end within ``tol`` of ``x_op``
        (:func:`converged`)."""
        return self.ok & converged(self.x, x_op, tol, wrap=wrap)


def converged(x, x_op, tol, *, wrap=()) -> np.ndarray:
    """(B,) True where every entry of ``x`` ``(B, n)`` is finite and within ``tol`` (a
    number or ``(n,)``, state units) of ``x_op`` ``(n,)``; entries at the indices ``wrap``
    are compared modulo 2π."""
    x = np.atleast_2d(np.asarray(x, float))
    x_op = check_vector("x_op", x_op, x.shape[1])
    tol = np.broadcast_to(np.asarray(tol, float), x_op.shape)
    if np.any(~(tol >= 0)):
        raise ValueError(f"tol must be >= 0; found {tol}")
    error = x - x_op
    for i in wrap:
        error[:, i] = np.angle(np.exp(1j * error[:, i]))
    with np.errstate(invalid="ignore"):
        return np.all(np.abs(error) <= tol, axis=1)


def _whole(name: str, value: float, dt: float) -> int:
    count = round(value / dt)
    if count < 1 or abs(count * dt - value) > 1e-9 * value:
        raise ValueError(f"{name} ({value}) must be a whole multiple of dt ({dt})")
    return count


def simulate_batch(
    model: PlantModel,
    law,
    x0,
    duration: float,
    dt: float,
    *,
    record_every: int | None = None,
    bound=1e6,
    threads: int | None = None,
) -> BatchResult:
    r"""Simulate ``law`` closing the loop on ``model`` from every row of ``x0``.

    RK4 with a fixed step ``dt`` [s] for ``duration`` [s] (a whole number of steps); a
    law with a ``period`` samples from t = 0 every ``period`` (a whole number of steps)
    and holds ``u``. Equivalent to the Drake diagram ``Plant(model)`` + the law's block
    (see :class:`StateFeedbackLaw`, :class:`PidLaw`) under RK4 at ``dt``.

    Parameters
    ----------
    model : PlantModel
        A continuous model whose dynamics have a symbolic form (every model of
        ``modelfirst.systems.plants``); compiled on first use (about a second).
    law : StateFeedbackLaw or PidLaw
    x0 : array (B, n) or (n,)
        Initial plant states; the law's state starts at the block's default.
    record_every : int or None
        Record the plant state every this many steps (``BatchResult.trajectory``).
    bound : float or array (n,)
        A state stops (``OUT_OF_BOUND``) when a plant state entry exceeds it in absolute
        value (inf: never); a non-finite entry stops it too (``NON_FINITE``). A row of
        ``x0`` that fails these checks is flagged at t = 0 and not simulated.
    threads : int or None
        Worker threads (default: the CPU count). The results do not depend on it.
    """
    if not isinstance(model, PlantModel):
        raise TypeError(f"model must be a PlantModel; found {type(model).__name__}")
    if model.period is not None:
        raise ValueError(
            f"simulate_batch integrates continuous models; {type(model).__name__} is discrete"
        )
    if not isinstance(law, (StateFeedbackLaw, PidLaw)):
        raise TypeError(f"law must be a StateFeedbackLaw or a PidLaw; found {type(law).__name__}")
    law.check(model)
    n, m = model.num_states, model.num_inputs
    x0 = check_batch("x0", np.asarray(x0, float), n)
    if x0.ndim > 2:
        raise ValueError(f"x0 must have shape ({n},) or (B, {n}); found {x0.shape}")
    x0 = np.atleast_2d(x0)
    dt = check_positive("dt", dt)
    steps = _whole("duration", check_positive("duration", duration), dt)
    ratio = 0 if law.period is None else _whole("period", law.period, dt)
    if record_every is not None and (
        isinstance(record_every, bool)
        or not isinstance(record_every, numbers.Integral)
        or record_every < 1
    ):
        raise ValueError(f"record_every must be a positive integer or None; found {record_every!r}")
    stride = record_every or 0
    limit = np.asarray(bound, float)
    limit = np.broadcast_to(limit, (n,)).copy() if limit.ndim == 0 else limit
    if limit.shape != (n,) or np.any(~(limit > 0)):
        raise ValueError(f"bound must be > 0, a number or shape ({n},); found {bound!r}")
    if threads is None:
        threads = os.cpu_count() or 1
    if isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or threads < 1:
        raise ValueError(f"threads must be a positive integer or None; found {threads!r}")

    compiled = compile_dynamics(model)
    p = np.ascontiguousarray(law.parameters(model), dtype=float)
    B, nc, nd = x0.shape[0], law.continuous_states, law.discrete_states
    samples = steps // stride + 1 if stride else 0
    x_out = x0.copy()
    z_out = np.zeros((B, nc + nd))
    status = np.zeros(B, dtype=np.int64)
    t_final = np.full(B, steps * dt)
    trajectory = np.full((B, samples, n), np.nan)
    with np.errstate(invalid="ignore"):
        status[np.any(np.abs(x0) > limit, axis=1)] = BatchStatus.OUT_OF_BOUND
    status[~np.all(np.isfinite(x0), axis=1)] = BatchStatus.NON_FINITE
    t_final[status != 0] = 0.0

    def run(kernel, rows):
        lanes = rows.size
        S = np.zeros((n + nc, lanes))
        S[:n] = x0[rows].T
        Zd = np.zeros((nd, lanes))
        chunk_status = status[rows].copy()
        chunk_t = t_final[rows].copy()
        chunk_trajectory = np.full((samples, n, lanes), np.nan)
        if samples:
            chunk_trajectory[0] = np.where(chunk_status == 0, S[:n], np.nan)
        far = np.zeros(lanes, dtype=np.bool_)
        kernel(
            S,
            Zd,
            n,
            m,
            steps,
            dt,
            ratio,
            stride,
            limit,
            p,
            chunk_status,
            chunk_t,
            chunk_trajectory,
            far,
        )
        x_out[rows] = S[:n].T
        z_out[rows] = np.concatenate([S[n:], Zd]).T
        status[rows], t_final[rows] = chunk_status, chunk_t
        trajectory[rows] = chunk_trajectory.transpose(2, 0, 1)
        return rows[far]

    def run_all(kernel, rows):
        chunks = [rows[i : i + LANES] for i in range(0, rows.size, LANES)]
        if threads == 1 or len(chunks) == 1:
            return np.concatenate([run(kernel, chunk) for chunk in chunks] or [rows[:0]])
        with ThreadPoolExecutor(min(threads, len(chunks))) as pool:
            return np.concatenate(list(pool.map(lambda chunk: run(kernel, chunk), chunks)))

    rows = np.arange(B)
    far = run_all(_kernel(compiled.fast, law), rows)
    if far.size:  # trigonometric arguments beyond the fast reduction: libm from the start
        status[far], t_final[far] = 0, steps * dt
        run_all(_kernel(compiled.exact, law), far)
    return BatchResult(
        x=x_out,
        controller_state=z_out,
        status=status,
        t_final=t_final,
        t=np.arange(samples) * stride * dt if stride else None,
        trajectory=trajectory if stride else None,
    )
