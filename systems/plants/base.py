"""One plant model, many uses: the :class:`Plant` LeafSystem and batch numerics.

A *model* (a frozen dataclass such as :class:`~modelfirst.systems.plants.Unicycle`) holds
the physical parameters and writes its dynamics once, in
:meth:`PlantModel.dynamics`, generically over the scalar type and vectorised
over a batch of states. :class:`Plant` wraps any model into a Drake
``LeafSystem`` that supports scalar conversion (float, ``AutoDiffXd``,
``symbolic.Expression``), so ``Linearize``, ``LinearQuadraticRegulator`` and
``SteadyStateKalmanFilter`` work on it directly.

``Plant(model, backend="symbolic")`` builds the same plant as a C++ Diagram
(:class:`SymbolicPlant`: a ``SymbolicVectorSystem`` of the same ``model.dynamics``
evaluated on symbolic variables), about ten times faster to simulate, with the same
ports. :func:`set_plant_state` / :func:`plant_state` set and read the state of either.

Example
-------
>>> from pydrake.systems.framework import DiagramBuilder
>>> from modelfirst.systems.plants import Plant, Unicycle
>>> builder = DiagramBuilder()
>>> robot = builder.AddSystem(Plant(Unicycle()))
>>> robot.get_input_port().get_name()
'command'
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pydrake.symbolic as sym
from pydrake.systems.framework import BasicVector_, Diagram, DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import (
    AffineSystem,
    Demultiplexer,
    Multiplexer,
    SymbolicVectorSystem,
)
from pydrake.systems.scalar_conversion import TemplateSystem

from modelfirst.systems.numerics import is_float_array
from modelfirst.systems.validation import check_batch, check_choice, check_vector

BACKENDS = ("python", "symbolic")
"""The implementations of :class:`Plant`: a Python ``LeafSystem`` or a C++ Diagram."""


@dataclass(frozen=True)
class OutputSpec:
    """An output port of a plant: ``fn(x, u)`` -> vector of ``size``.

    ``feedthrough`` is True when the output reads the input ``u``.
    """

    name: str
    size: int
    fn: Callable
    feedthrough: bool = False


@dataclass(frozen=True)
class Equilibrium:
    """An operating point f(x, u) = 0 (or x = f(x, u) for a discrete plant)."""

    x: np.ndarray
    u: np.ndarray


def pose_output() -> OutputSpec:
    """The planar ``pose`` (x [m], y [m], θ [rad]) of a mobile base: states 0..2."""
    return OutputSpec("pose", 3, lambda x, u: x[..., :3])


class PlantModel:
    """Interface every plant model implements.

    Subclasses define the class attributes below and :meth:`dynamics`.
    ``period`` is ``None`` for a continuous-time plant (``dynamics`` returns
    ẋ) and the sample period in seconds for a discrete-time plant
    (``dynamics`` returns x[k+1]).
    """

    state_names: tuple[str, ...] = ()
    input_port_name: str = "control"
    input_names: tuple[str, ...] = ()
    period: float | None = None

    @property
    def num_states(self) -> int:
        return len(self.state_names)

    @property
    def num_inputs(self) -> int:
        return len(self.input_names)

    def default_state(self) -> np.ndarray:
        """Initial state of a new Context (zeros unless a model says otherwise)."""
        return np.zeros(self.num_states)

    def dynamics(self, x, u):
        """ẋ = f(x, u) (or x[k+1]) for one state ``(n,)`` or a batch ``(..., n)``."""
        raise NotImplementedError

    def outputs(self) -> tuple[OutputSpec, ...]:
        """Output ports; every plant has ``state`` (the full state vector)."""
        return (OutputSpec("state", self.num_states, lambda x, u: x),)

    def safe_input(self) -> np.ndarray:
        """Input applied when the input port carries a non-finite value."""
        return np.zeros(self.num_inputs)

    def f(self, x, u):
        """Batch dynamics with shape checks: ``x`` ``(..., n)``, ``u`` ``(..., m)``."""
        x = check_batch("x", x, self.num_states)
        u = check_batch("u", u, self.num_inputs)
        return self.dynamics(x, u)


def _expressions(values, size: int, what: str) -> np.ndarray:
    """``values`` as a ``(size,)`` array of ``symbolic.Expression`` (``what`` names it)."""
    array = np.asarray(values, dtype=object)
    if array.shape != (size,):
        raise ValueError(f"{what} must have shape ({size},); found {array.shape}")
    out = np.empty(size, dtype=object)
    for i, value in enumerate(array):
        if isinstance(value, sym.Expression):
            out[i] = value
        elif isinstance(value, sym.Variable):
            out[i] = sym.Expression(value)
        elif isinstance(value, (float, int, np.floating, np.integer)):
            out[i] = sym.Expression(float(value))
        else:
            raise ValueError(
                f"{what}[{i}] is not a symbolic expression; found {type(value).__name__}"
            )
    return out


def _symbolic_call(model, fn, x, u, size: int, what: str) -> np.ndarray:
    """``fn(x, u)`` on symbolic arrays, with a clear error when the model cannot do it."""
    name = type(model).__name__
    try:
        with np.errstate(all="ignore"):
            values = fn(x, u)
    except Exception as error:  # any failure of the model's code on Expressions
        raise ValueError(
            f"{name}: {what} cannot be evaluated on symbolic variables "
            f"({type(error).__name__}: {error}); use backend='python'"
        ) from error
    return _expressions(values, size, f"{name} {what}")


def symbolic_dynamics(model: PlantModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, u, f)``: ``model.dynamics`` evaluated on fresh symbolic variables.

    ``x`` ``(n,)`` and ``u`` ``(m,)`` are arrays of ``symbolic.Variable`` named
    ``x(i)`` / ``u(j)``; ``f`` ``(n,)`` holds the ``symbolic.Expression`` of ẋ (or of
    x[k+1] for a discrete model). Raises ``ValueError`` for a model whose dynamics cannot
    be written with Drake's symbolic functions.
    """
    if not isinstance(model, PlantModel):
        raise TypeError(f"model must be a PlantModel; found {type(model).__name__}")
    x = sym.MakeVectorVariable(model.num_states, "x")
    u = sym.MakeVectorVariable(model.num_inputs, "u")
    f = _symbolic_call(
        model,
        model.dynamics,
        _expressions(x, x.size, "x"),
        _expressions(u, u.size, "u"),
        model.num_states,
        "dynamics",
    )
    return x, u, f


class SymbolicPlant(Diagram):
    r"""``Plant(model, backend="symbolic")``: the plant as a C++ Diagram.

    .. pydrake_system::

        name: SymbolicPlant
        input_ports:
        - <model.input_port_name>
        output_ports:
        - state
        - <model-specific outputs, in the order of model.outputs()>

    The same ports, sizes and numbers as :class:`Plant` (a Python ``LeafSystem``), from
    the same ``model.dynamics`` and ``OutputSpec.fn`` evaluated once on symbolic
    variables: a ``SymbolicVectorSystem`` (continuous, or discrete with period
    ``model.period``) holds the state and computes every output that does not read the
    input (a ``Demultiplexer`` splits them by name). A feedthrough output (one that reads
    the input, such as a unicycle's requested ``wheel_speeds``) must be affine in
    ``(x, u)``: it is an ``AffineSystem`` of ``[x; u]`` (a ``Multiplexer``), so that the
    ``state`` output stays free of feedthrough and loops close without algebraic loops.
    Every block is C++: a simulation makes no Python call, and the Diagram converts to
    ``AutoDiffXd`` and ``Expression`` (``Linearize``, LQR, Kalman builders).

    **Non-finite inputs.** The dynamics read each input entry as
    ``if_then_else(Σ_j |u_j| < inf, u_i, safe_i)`` (a NaN or an inf fails the
    comparison; so would finite entries summing beyond 1.8e308), in the C++
    expressions: the safe input ``model.safe_input()`` replaces the whole input, as in
    the Python plant, and the state is never poisoned. Substitutions are not counted:
    ``count_input_faults=True`` is a ``ValueError`` (count with ``backend="python"``). A
    feedthrough output reads the raw input (a NaN input gives a NaN there, where the
    Python plant shows the output for the safe input).

    **State.** The state lives in the inner system's context; set it with
    :func:`set_plant_state` (``plant_state`` reads it), which works for both backends.
    For a plant alone, the Diagram's own continuous (or discrete group 0) state is the
    plant's, so ``context.SetContinuousState(x)`` also works. A new context starts at
    zero: a model whose ``default_state()`` is not zero is a ``ValueError``.

    **Discrete models: pure-discrete diagrams only.** Drake 1.51's discrete
    ``SymbolicVectorSystem`` aborts the process (``DoCalcTimeDerivatives``: "condition
    'time_period_ == 0.0' failed") as soon as the Diagram around it has continuous state.
    Use a discrete ``SymbolicPlant`` with discrete or static blocks only; use
    ``backend="python"`` next to continuous blocks.

    :func:`~modelfirst.systems.simulation.plants_in` looks for the Python ``Plant``
    only: a ``SymbolicPlant`` is not part of a session's input-fault tally.
    """

    backend = "symbolic"
    counts_input_faults = False

    def __init__(self, model: PlantModel, *, count_input_faults: bool = False):
        Diagram.__init__(self)
        if not isinstance(model, PlantModel):
            raise TypeError(f"Plant expects a PlantModel; found {type(model).__name__}")
        if not isinstance(count_input_faults, bool):
            raise TypeError(
                f"count_input_faults must be a bool; found {type(count_input_faults).__name__}"
            )
        name = type(model).__name__
        if count_input_faults:
            raise ValueError(
                "count_input_faults=True needs backend='python': the symbolic backend "
                "replaces non-finite inputs by the safe input without counting them"
            )
        if model.num_inputs == 0:
            raise ValueError(f"backend='symbolic' needs a model with inputs; {name} has none")
        if np.any(np.asarray(model.default_state(), float) != 0.0):
            raise ValueError(
                f"backend='symbolic' starts from the zero state; {name}.default_state() is "
                f"{model.default_state()} (use backend='python')"
            )
        self.model = model
        x = sym.MakeVectorVariable(model.num_states, "x")
        u = sym.MakeVectorVariable(model.num_inputs, "u")
        x_expr, u_expr = _expressions(x, x.size, "x"), _expressions(u, u.size, "u")
        # One relational condition (a sum), not a conjunction: Drake differentiates
        # if_then_else only through a relational formula (ToAutoDiffXd, Linearize).
        finite = sum(abs(entry) for entry in u_expr) < np.inf
        safe = check_vector(f"{name}.safe_input()", model.safe_input(), model.num_inputs)
        u_safe = [
            sym.if_then_else(finite, entry, value)
            for entry, value in zip(u_expr, safe, strict=True)
        ]
        dynamics = _symbolic_call(
            model, model.dynamics, x_expr, np.array(u_safe), x.size, "dynamics"
        )
        specs = model.outputs()
        held = [spec for spec in specs if not spec.feedthrough]
        passing = [spec for spec in specs if spec.feedthrough]
        if "state" not in [spec.name for spec in held]:
            raise ValueError(f"{name}.outputs() needs a 'state' output that is not feedthrough")
        builder = DiagramBuilder()
        self._system = builder.AddNamedSystem(
            "dynamics",
            SymbolicVectorSystem(
                state=x,
                input=u,
                dynamics=dynamics,
                output=self._stack(model, held, x_expr, np.zeros(model.num_inputs)),
                time_period=0.0 if model.period is None else model.period,
            ),
        )
        input_name = model.input_port_name
        builder.ExportInput(self._system.get_input_port(), input_name)
        ports = self._split(builder, self._system.get_output_port(), held, "held_outputs")
        if passing:
            xu = np.concatenate([x, u])
            outputs = self._stack(model, passing, x_expr, u_expr)
            try:
                D, y0 = sym.DecomposeAffineExpressions(outputs, xu)
            except RuntimeError as error:
                raise ValueError(
                    f"{name}: backend='symbolic' needs feedthrough outputs affine in (x, u); "
                    f"{[spec.name for spec in passing]} are not ({error}); use backend='python'"
                ) from error
            both = builder.AddNamedSystem("state_and_input", Multiplexer([x.size, u.size]))
            feedthrough = builder.AddNamedSystem(
                "feedthrough_outputs",
                AffineSystem(
                    np.zeros((0, 0)),
                    np.zeros((0, xu.size)),
                    np.zeros(0),
                    np.zeros((D.shape[0], 0)),
                    D,
                    y0,
                ),
            )
            builder.Connect(ports["state"], both.get_input_port(0))
            builder.ConnectInput(input_name, both.get_input_port(1))
            builder.Connect(both.get_output_port(0), feedthrough.get_input_port())
            ports |= self._split(
                builder, feedthrough.get_output_port(), passing, "feedthrough_split"
            )
        for spec in specs:
            builder.ExportOutput(ports[spec.name], spec.name)
        builder.BuildInto(self)

    @staticmethod
    def _stack(model, specs, x, u) -> np.ndarray:
        parts = [
            _symbolic_call(model, spec.fn, x, u, spec.size, f"output {spec.name!r}")
            for spec in specs
        ]
        return np.concatenate(parts)

    @staticmethod
    def _split(builder, port, specs, name) -> dict:
        """{output name: port} for the ``specs`` stacked in ``port`` (one Demux if several)."""
        if len(specs) == 1:
            return {specs[0].name: port}
        demux = builder.AddNamedSystem(name, Demultiplexer([spec.size for spec in specs]))
        builder.Connect(port, demux.get_input_port(0))
        return {spec.name: demux.get_output_port(i) for i, spec in enumerate(specs)}

    def state_system(self):
        """The inner ``SymbolicVectorSystem`` that holds the plant's state."""
        return self._system


def _state_holder(plant):
    if isinstance(plant, SymbolicPlant):
        return plant.state_system()
    if isinstance(plant, Plant_[None]):
        return plant
    raise TypeError(f"plant must be a Plant or a SymbolicPlant; found {type(plant).__name__}")


def set_plant_state(plant, root_context, x) -> None:
    """Set the state ``x`` ``(n,)`` of ``plant`` (either backend) in ``root_context``.

    ``root_context`` is the context of the outermost Diagram that contains ``plant``
    (or the plant's own context when it is simulated alone). The state is the
    continuous state of a continuous model and discrete-state group 0 of a discrete one
    (an input-fault counter, if any, is left alone).
    """
    holder = _state_holder(plant)
    x = check_vector("x", x, plant.model.num_states)
    context = holder.GetMyMutableContextFromRoot(root_context)
    if plant.model.period is None:
        context.SetContinuousState(x)
    else:
        context.SetDiscreteState(0, x)


def plant_state(plant, root_context) -> np.ndarray:
    """The state ``(n,)`` of ``plant`` (either backend) in ``root_context`` (a copy)."""
    context = _state_holder(plant).GetMyContextFromRoot(root_context)
    if plant.model.period is None:
        return context.get_continuous_state_vector().CopyToVector()
    return context.get_discrete_state(0).CopyToVector()


@TemplateSystem.define("Plant_")
def Plant_(T):
    class Impl(LeafSystem_[T]):
        r"""Drake system for any :class:`PlantModel`.

        .. pydrake_system::

            name: Plant
            input_ports:
            - <model.input_port_name> (command, control or wheel_speeds)
            output_ports:
            - state
            - <model-specific outputs such as pose or wheel_speeds>
            - input_faults (only with count_input_faults=True)

        Non-finite input values (NaN, inf) are replaced by the model's
        :meth:`~PlantModel.safe_input` (motors off), so a faulty upstream block
        cannot poison the integrator.

        With ``count_input_faults=True`` the substitution is not silent: the
        ``input_faults`` output (size 1, a count, a non-negative integer held in a
        float) says how often it happened, in a discrete-state group of its own (the
        plant's own state and trajectory are unchanged, bit for bit):

        - discrete plant (``model.period`` set): the number of periodic updates whose
          input (the value the update read) had a non-finite entry. The count moves
          with the state: after the update at :math:`t_k` it covers updates
          :math:`0..k`.
        - continuous plant: the number of simulator steps (positive-length advances of
          Drake's ``Simulator``) whose input was non-finite at the step's end time, as
          the integrator saw it there, before the events due at that time — for an
          input held between samples (a discrete controller, a zero-order hold) that is
          the value applied throughout the step. A per-step unrestricted update checks
          the step just ended at the start of the next one; the port adds the last
          step's check while that event is pending, so at the end of a simulation
          every step is counted (the port therefore reads the input: do not feed it
          back into the plant's input). A step shorter than a controller sample counts
          once per step, so the count depends on the integrator's steps; the time spent
          under a faulty input is not measured.

        Only float inputs are checked: the ``AutoDiffXd`` and ``Expression``
        instantiations (``ToAutoDiffXd``, ``ToSymbolic``) keep the port and never
        count. The counter is state: Drake's ``Linearize`` (and the LQR / Kalman
        builders that call it) accepts only a purely continuous or a single-group
        discrete state, and *aborts the process* on a counting plant — linearise
        ``Plant(model)`` (the default, ``count_input_faults=False``), which has neither
        the port nor the counter. The plant's own state of a counting discrete plant is
        discrete-state group 0.

        ``backend`` (one of :data:`BACKENDS`): ``"python"`` (default) builds this
        ``LeafSystem``; ``Plant(model, backend="symbolic")`` returns a
        :class:`SymbolicPlant` instead (a C++ Diagram with the same ports: float only,
        no input-fault counter). :func:`set_plant_state` sets the state of either.
        """

        backend = "python"

        def __new__(cls, *args, backend="python", **kwargs):
            check_choice("backend", backend, BACKENDS)
            if backend == "python":
                return LeafSystem_[T].__new__(cls)
            if T is not float:
                raise ValueError(
                    "backend='symbolic' builds a float Diagram; convert it with "
                    "ToAutoDiffXd() or ToSymbolic()"
                )
            return SymbolicPlant(*args, **kwargs)

        def _construct(self, model, converter=None, *, count_input_faults=False, backend="python"):
            # ``backend`` was handled by ``__new__`` (only "python" gets here).
            LeafSystem_[T].__init__(self, converter)
            if not isinstance(model, PlantModel):
                raise TypeError(f"Plant expects a PlantModel; found {type(model).__name__}")
            if not isinstance(count_input_faults, bool):
                raise TypeError(
                    f"count_input_faults must be a bool; found {type(count_input_faults).__name__}"
                )
            self.model = model
            self.counts_input_faults = count_input_faults
            self._input = self.DeclareVectorInputPort(model.input_port_name, model.num_inputs)
            x0 = BasicVector_[T](model.default_state())
            if model.period is None:
                self.DeclareContinuousState(x0)
                state_ticket = self.xc_ticket()
            else:
                self._x = self.DeclareDiscreteState(x0)
                self.DeclarePeriodicDiscreteUpdateEvent(model.period, 0.0, self._update)
                state_ticket = self.discrete_state_ticket(self._x)
            for spec in model.outputs():
                tickets = {state_ticket}
                if spec.feedthrough:
                    tickets.add(self.all_input_ports_ticket())
                self.DeclareVectorOutputPort(
                    spec.name,
                    spec.size,
                    self._make_output(spec),
                    prerequisites_of_calc=tickets,
                )
            if count_input_faults:
                self._declare_fault_counter()

        def _construct_copy(self, other, converter=None):
            Impl._construct(
                self,
                other.model,
                converter=converter,
                count_input_faults=other.counts_input_faults,
            )

        def _declare_fault_counter(self):
            # Discrete plant: [count], advanced by the plant's own periodic update.
            # Continuous plant: [count, t_checked], t_checked the time of the last
            # check (NaN before the first Simulator initialisation: no step yet).
            if self.model.period is not None:
                self._faults = self.DeclareDiscreteState(1)
                tickets = {self.discrete_state_ticket(self._faults)}
            else:
                self._faults = self.DeclareDiscreteState(BasicVector_[T]([0.0, np.nan]))
                self.DeclareInitializationUnrestrictedUpdateEvent(self._check_step)
                self.DeclarePerStepUnrestrictedUpdateEvent(self._check_step)
                tickets = {
                    self.discrete_state_ticket(self._faults),
                    self.time_ticket(),
                    self.all_input_ports_ticket(),
                }
            self.DeclareVectorOutputPort(
                "input_faults", 1, self._calc_input_faults, prerequisites_of_calc=tickets
            )

        def _state(self, context):
            if self.model.period is None:
                return context.get_continuous_state_vector().CopyToVector()
            return context.get_discrete_state(self._x).CopyToVector()

        def _u_and_fault(self, context):
            """The input the dynamics use and whether it replaced a non-finite one."""
            u = self._input.Eval(context)
            if is_float_array(u) and not np.all(np.isfinite(u)):
                return self.model.safe_input(), True
            return u, False

        def _u(self, context):
            return self._u_and_fault(context)[0]

        def _make_output(self, spec):
            def calc(context, output):
                u = self._u(context) if spec.feedthrough else np.zeros(self.model.num_inputs)
                output.SetFromVector(spec.fn(self._state(context), u))

            return calc

        def _dynamics(self, context, u):
            x = self._state(context)
            if is_float_array(x):
                return self.model.dynamics(x, u)
            # numpy reads the FPU flags after object-dtype loops; Drake's scalar
            # types raise them internally, which would surface as spurious warnings.
            with np.errstate(all="ignore"):
                return self.model.dynamics(x, u)

        def DoCalcTimeDerivatives(self, context, derivatives):
            xdot = self._dynamics(context, self._u(context))
            derivatives.get_mutable_vector().SetFromVector(xdot)

        def _update(self, context, discrete_state):
            u, fault = self._u_and_fault(context)
            discrete_state.get_mutable_vector(self._x).SetFromVector(self._dynamics(context, u))
            if fault and self.counts_input_faults:
                counter = discrete_state.get_mutable_vector(self._faults)
                counter.SetAtIndex(0, counter.GetAtIndex(0) + 1.0)

        def _pending_fault(self, context) -> bool:
            """Continuous plant: a step ended after the last check, with a faulty input."""
            t_checked = context.get_discrete_state(self._faults).GetAtIndex(1)
            if not isinstance(t_checked, float) or np.isnan(t_checked):
                return False  # a non-float scalar type, or no step since initialisation
            return context.get_time() > t_checked and self._u_and_fault(context)[1]

        def _check_step(self, context, state):
            t_checked = context.get_discrete_state(self._faults).GetAtIndex(1)
            if not isinstance(t_checked, float):
                return  # AutoDiffXd / Expression: never counted
            counter = state.get_mutable_discrete_state(self._faults)
            if self._pending_fault(context):
                counter.SetAtIndex(0, counter.GetAtIndex(0) + 1.0)
            counter.SetAtIndex(1, context.get_time())

        def _calc_input_faults(self, context, output):
            count = context.get_discrete_state(self._faults).GetAtIndex(0)
            if self.model.period is None and self._pending_fault(context):
                count = count + 1.0
            output.SetAtIndex(0, count)

    return Impl


Plant = Plant_[None]
"""``Plant(model)``: the float instantiation of :func:`Plant_`."""
