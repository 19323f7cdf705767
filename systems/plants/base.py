"""One plant model, many uses: the :class:`Plant` LeafSystem and batch numerics.

A *model* (a frozen dataclass such as :class:`~modelfirst.systems.plants.Unicycle`) holds
the physical parameters and writes its dynamics once, in
:meth:`PlantModel.dynamics`, generically over the scalar type and vectorised
over a batch of states. :class:`Plant` wraps any model into a Drake
``LeafSystem`` that supports scalar conversion (float, ``AutoDiffXd``,
``symbolic.Expression``), so ``Linearize``, ``LinearQuadraticRegulator`` and
``SteadyStateKalmanFilter`` work on it directly.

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
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from modelfirst.systems.numerics import is_float_array
from modelfirst.systems.validation import check_batch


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
        """

        def _construct(self, model, converter=None, *, count_input_faults=False):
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
