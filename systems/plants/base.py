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
        """Drake system for any :class:`PlantModel`.

        .. pydrake_system::

            name: Plant
            input_ports:
            - <model.input_port_name> (command, control or wheel_speeds)
            output_ports:
            - state
            - <model-specific outputs such as pose or wheel_speeds>

        Non-finite input values (NaN, inf) are replaced by the model's
        :meth:`~PlantModel.safe_input` (motors off), so a faulty upstream block
        cannot poison the integrator.
        """

        def _construct(self, model, converter=None):
            LeafSystem_[T].__init__(self, converter)
            if not isinstance(model, PlantModel):
                raise TypeError(f"Plant expects a PlantModel; found {type(model).__name__}")
            self.model = model
            self._input = self.DeclareVectorInputPort(model.input_port_name, model.num_inputs)
            x0 = BasicVector_[T](model.default_state())
            if model.period is None:
                self.DeclareContinuousState(x0)
            else:
                self.DeclareDiscreteState(x0)
                self.DeclarePeriodicDiscreteUpdateEvent(model.period, 0.0, self._update)
            for spec in model.outputs():
                tickets = {self.all_state_ticket()}
                if spec.feedthrough:
                    tickets.add(self.all_input_ports_ticket())
                self.DeclareVectorOutputPort(
                    spec.name,
                    spec.size,
                    self._make_output(spec),
                    prerequisites_of_calc=tickets,
                )

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.model, converter=converter)

        def _state(self, context):
            if self.model.period is None:
                return context.get_continuous_state_vector().CopyToVector()
            return context.get_discrete_state_vector().CopyToVector()

        def _u(self, context):
            u = self._input.Eval(context)
            if is_float_array(u) and not np.all(np.isfinite(u)):
                return self.model.safe_input()
            return u

        def _make_output(self, spec):
            def calc(context, output):
                u = self._u(context) if spec.feedthrough else np.zeros(self.model.num_inputs)
                output.SetFromVector(spec.fn(self._state(context), u))

            return calc

        def _dynamics(self, context):
            x, u = self._state(context), self._u(context)
            if is_float_array(x):
                return self.model.dynamics(x, u)
            # numpy reads the FPU flags after object-dtype loops; Drake's scalar
            # types raise them internally, which would surface as spurious warnings.
            with np.errstate(all="ignore"):
                return self.model.dynamics(x, u)

        def DoCalcTimeDerivatives(self, context, derivatives):
            derivatives.get_mutable_vector().SetFromVector(self._dynamics(context))

        def _update(self, context, discrete_state):
            discrete_state.get_mutable_vector().SetFromVector(self._dynamics(context))

    return Impl


Plant = Plant_[None]
"""``Plant(model)``: the float instantiation of :func:`Plant_`."""
