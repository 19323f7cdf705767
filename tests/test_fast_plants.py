"""The symbolic (C++) backend of Plant: the same ports, numbers and linearisation as the
Python plant, for every model."""

import math
from dataclasses import dataclass

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.symbolic import Expression
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram_, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from modelfirst.analysis.linear import linearize
from modelfirst.systems.numerics import stack
from modelfirst.systems.plants import (
    Ackermann,
    CartPole,
    DcMotor,
    DcMotorCurrent,
    DiscreteMotor,
    DoubleIntegrator,
    Holonomic,
    LinearPlant,
    Multicopter,
    MulticopterVelocity,
    Pendulum,
    PlanarArm,
    Plant,
    PlantModel,
    SymbolicPlant,
    Unicycle,
    plant_state,
    set_plant_state,
    symbolic_dynamics,
)

STEP = 1.0 / 1024.0  # [s] fixed RK3 step, exact in binary: both plants take the same steps
DURATION = 0.75  # [s]

# Every model of systems/plants/__init__.py (each input variant), with an operating point
# (x, u) where the model is at equilibrium, for the linearisation.
MODELS = {
    "unicycle": (Unicycle(), [1.0, 2.0, 0.3], [0.0, 0.0]),
    "unicycle-lag": (
        Unicycle(input="wheel_speeds", motor_time_constant=0.05),
        [1, 2, 0.3, 0, 0],
        [0, 0],
    ),
    "ackermann": (Ackermann(), [0.5, -1.0, 2.0], [0.0, 0.2]),
    "ackermann-acceleration": (Ackermann(input="acceleration"), [0.5, -1.0, 2.0, 0.0], [0, 0.2]),
    "holonomic": (Holonomic(), [0.5, 0.2, -1.0], [0.0, 0.0, 0.0]),
    "mecanum": (Holonomic(input="wheel_speeds"), [0.5, 0.2, -1.0], [0.0] * 4),
    "arm": (PlanarArm(link_lengths=(1.0, 0.7, 0.5)), [0.1, 0.2, 0.3], [0.0] * 3),
    "arm-limited": (PlanarArm(velocity_limit=2.0), [0.1, -0.2], [0.0, 0.0]),
    "pendulum": (Pendulum(), [math.pi, 0.0], [0.0]),
    "cart-pole": (CartPole(), [0.0, math.pi, 0.0, 0.0], [0.0]),
    "motor": (DcMotor(), [2.0], [1.0]),
    "motor-current": (DcMotorCurrent(), [0.0, 0.0], [0.0]),
    "discrete-motor": (DiscreteMotor(), [0.0], [0.0]),
    "double-integrator": (DoubleIntegrator(), [0.3, 0.0], [0.0]),
    "multicopter": (Multicopter(), Multicopter().hover().x, Multicopter().hover().u),
    "multicopter-velocity": (MulticopterVelocity(), MulticopterVelocity().hover().x, [0.0] * 4),
    "linear": (LinearPlant([[0.0, 1.0], [-2.0, -0.5]], [[0.0], [1.0]], [[1.0, 0.0]]), [0, 0], [0]),
    "linear-discrete": (
        LinearPlant([[0.9, 0.1], [0.0, 0.8]], [[0.0], [0.1]], period=1.0 / 64.0),
        [0.0, 0.0],
        [0.0],
    ),
}


def ports(system, kind):
    count = getattr(system, f"num_{kind}_ports")()
    return [
        (
            getattr(system, f"get_{kind}_port")(i).get_name(),
            getattr(system, f"get_{kind}_port")(i).size(),
        )
        for i in range(count)
    ]


def run(plant, model, x0, inputs, times):
    """Simulate ``plant`` under the piecewise-constant ``inputs`` (rows held from ``times``)
    by fixed-step RK3 at STEP; every output logged every 1/64 s, and the final state."""
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times, inputs.T)))
    builder.Connect(source.get_output_port(), plant.get_input_port())
    loggers = {
        name: LogVectorOutput(plant.GetOutputPort(name), builder, 1.0 / 64.0)
        for name, _ in ports(plant, "output")
    }
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    set_plant_state(plant, context, x0)
    simulator = Simulator(diagram, context)
    integrator = simulator.get_mutable_integrator()  # Drake's RK3, in fixed-step mode
    integrator.set_fixed_step_mode(True)
    integrator.set_maximum_step_size(STEP)
    simulator.AdvanceTo(DURATION)
    logs = {name: logger.FindLog(context).data() for name, logger in loggers.items()}
    return logs, plant_state(plant, context)


@pytest.mark.parametrize("key", MODELS)
def test_symbolic_backend_has_the_same_ports_and_numbers_along_a_seeded_trajectory(key):
    model, x_eq, _ = MODELS[key]
    rng = np.random.default_rng(1500 + list(MODELS).index(key))
    python, symbolic = Plant(model), Plant(model, backend="symbolic")
    assert isinstance(symbolic, SymbolicPlant) and symbolic.model is model
    assert ports(symbolic, "input") == ports(python, "input")
    assert ports(symbolic, "output") == ports(python, "output")
    for i in range(python.num_output_ports()):  # feedthrough declared alike (no false loops)
        assert symbolic.HasDirectFeedthrough(0, i) == python.HasDirectFeedthrough(0, i)
    x0 = np.asarray(x_eq, float) + 0.2 * rng.normal(size=model.num_states)
    times = np.concatenate([[0.0], np.sort(rng.uniform(0.0, DURATION, 12))])
    inputs = 0.5 * rng.normal(size=(times.size, model.num_inputs))
    if isinstance(model, Multicopter):
        inputs[:, 3] += model.hover().u[3]
    logs_python, final_python = run(python, model, x0, inputs, times)
    logs_symbolic, final_symbolic = run(symbolic, model, x0, inputs, times)
    assert np.abs(final_python - x0).max() > 1e-3  # the trajectory goes somewhere
    np.testing.assert_allclose(final_symbolic, final_python, rtol=1e-12, atol=1e-12)
    for name, data in logs_python.items():
        assert logs_symbolic[name].shape == data.shape
        np.testing.assert_allclose(logs_symbolic[name], data, rtol=1e-12, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("key", MODELS)
def test_symbolic_backend_linearises_like_the_python_plant(key):
    model, x_eq, u_eq = MODELS[key]
    python, symbolic = Plant(model), Plant(model, backend="symbolic")
    assert isinstance(symbolic.ToAutoDiffXd(), Diagram_[AutoDiffXd])
    assert isinstance(symbolic.ToSymbolic(), Diagram_[Expression])
    for name, _ in ports(python, "output"):
        expected = linearize(python, x_eq, u_eq, output_port=name)
        found = linearize(symbolic, x_eq, u_eq, output_port=name)
        for matrix in ("A", "B", "C", "D"):
            np.testing.assert_allclose(
                getattr(found, matrix)(), getattr(expected, matrix)(), rtol=1e-12, atol=1e-12
            )
        assert found.time_period() == expected.time_period()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_input_applies_the_safe_input_in_cpp(bad):
    model = CartPole()
    x = np.array([0.1, 0.4, -0.2, 0.3])
    derivatives = []
    for plant in (Plant(model), Plant(model, backend="symbolic")):
        context = plant.CreateDefaultContext()
        set_plant_state(plant, context, x)
        plant.get_input_port().FixValue(context, [bad])
        derivatives.append(plant.EvalTimeDerivatives(context).CopyToVector())
    np.testing.assert_array_equal(derivatives[0], model.dynamics(x, model.safe_input()))
    np.testing.assert_array_equal(derivatives[1], derivatives[0])
    # One bad entry replaces the whole input vector, as the Python plant does.
    robot = Unicycle()
    plant = Plant(robot, backend="symbolic")
    context = plant.CreateDefaultContext()
    plant.get_input_port().FixValue(context, [0.5, bad])
    np.testing.assert_array_equal(plant.EvalTimeDerivatives(context).CopyToVector(), np.zeros(3))
    motor = Plant(DiscreteMotor(), backend="symbolic")
    context = motor.CreateDefaultContext()
    set_plant_state(motor, context, [10.0])
    motor.get_input_port().FixValue(context, [bad])
    update = motor.EvalUniquePeriodicDiscreteUpdate(context).get_vector().CopyToVector()
    np.testing.assert_array_equal(update, [0.98 * 10.0])


def test_plant_state_helpers_work_for_both_backends_inside_a_diagram():
    for backend in ("python", "symbolic"):
        for model, x in ((Pendulum(), [0.3, -0.1]), (DiscreteMotor(), [2.5])):
            builder = DiagramBuilder()
            plant = builder.AddSystem(Plant(model, backend=backend))
            source = builder.AddSystem(ConstantVectorSource([1.0]))
            builder.Connect(source.get_output_port(), plant.get_input_port())
            diagram = builder.Build()
            context = diagram.CreateDefaultContext()
            np.testing.assert_array_equal(plant_state(plant, context), np.zeros(model.num_states))
            set_plant_state(plant, context, x)
            np.testing.assert_array_equal(plant_state(plant, context), x)
            np.testing.assert_array_equal(
                plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(context)), x
            )
            with pytest.raises(ValueError, match=r"x must have shape \(\d,\)"):
                set_plant_state(plant, context, np.zeros(3))
    with pytest.raises(TypeError, match="plant must be a Plant or a SymbolicPlant"):
        set_plant_state(ConstantVectorSource([1.0]), context, [0.0])


class SpinningWheel(PlantModel):
    """A model whose dynamics use ``math`` (floats only): no symbolic form."""

    state_names = ("angle",)
    input_names = ("torque",)

    def dynamics(self, x, u):
        return np.array([math.sin(x[0]) + u[0]])


@dataclass(frozen=True)
class StartsMoving(PlantModel):
    state_names = ("x",)
    input_names = ("u",)

    def default_state(self):
        return np.ones(1)

    def dynamics(self, x, u):
        return stack(u[..., 0])


def test_backend_errors_are_clear():
    with pytest.raises(ValueError, match="unknown backend 'cpp'; valid: python, symbolic"):
        Plant(Pendulum(), backend="cpp")
    with pytest.raises(ValueError, match="count_input_faults=True needs backend='python'"):
        Plant(Pendulum(), backend="symbolic", count_input_faults=True)
    with pytest.raises(TypeError, match="Plant expects a PlantModel; found str"):
        Plant("pendulum", backend="symbolic")
    with pytest.raises(ValueError, match="SpinningWheel: dynamics cannot be evaluated on symbolic"):
        Plant(SpinningWheel(), backend="symbolic")
    with pytest.raises(ValueError, match="SpinningWheel: dynamics cannot be evaluated"):
        symbolic_dynamics(SpinningWheel())
    with pytest.raises(ValueError, match=r"starts from the zero state; StartsMoving.default_state"):
        Plant(StartsMoving(), backend="symbolic")
    # The Python backend is unchanged, for float and the other scalar types.
    python = Plant(Pendulum(), backend="python", count_input_faults=True)
    assert python.backend == "python" and python.counts_input_faults
    assert python.ToAutoDiffXd().counts_input_faults


def test_symbolic_dynamics_are_the_model_dynamics():
    model = CartPole()
    x, u, f = symbolic_dynamics(model)
    point = np.array([0.1, 2.0, -0.3, 0.7]), np.array([1.5])
    env = dict(zip([*x, *u], [*point[0], *point[1]], strict=True))
    np.testing.assert_allclose(
        [e.Evaluate(env) for e in f], model.dynamics(*point), rtol=1e-14, atol=1e-14
    )
