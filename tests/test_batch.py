"""Batch closed-loop simulation: the compiled dynamics equal the models', the batch laws
give the Drake blocks' numbers (RK4 on the Drake diagram, and Drake's own Simulator),
blow-ups are flagged, and the results do not depend on threads or batch size."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, MatrixGain, ZeroOrderHold

from modelfirst.systems.batch import (
    LANES,
    TRIG_LIMIT,
    BatchStatus,
    PidLaw,
    StateFeedbackLaw,
    compile_dynamics,
    converged,
    simulate_batch,
)
from modelfirst.systems.controllers import DiscretePid, Pid, PidConfig, StateFeedback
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
    Unicycle,
    plant_state,
    set_plant_state,
)

DT = 1.0 / 512.0  # [s] RK4 step of the batch and of the oracle (exact in binary)
UPRIGHT = np.array([np.pi, 0.0])
K_PENDULUM = np.array([[25.0, 7.0]])  # stabilises the upright pendulum (poles in the LHP)

MODELS = [
    Unicycle(),
    Unicycle(input="wheel_speeds", motor_time_constant=0.05),
    Ackermann(),
    Ackermann(input="acceleration"),
    Holonomic(),
    Holonomic(input="wheel_speeds"),
    PlanarArm(link_lengths=(1.0, 0.7, 0.5)),
    PlanarArm(velocity_limit=2.0),
    Pendulum(),
    CartPole(),
    DcMotor(),
    DcMotorCurrent(),
    DiscreteMotor(),
    DoubleIntegrator(),
    Multicopter(),
    MulticopterVelocity(),
    LinearPlant([[0.0, 1.0], [-2.0, -0.5]], [[0.0], [1.0]]),
]


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_compiled_dynamics_equal_the_model_dynamics(model, rng):
    compiled = compile_dynamics(model)
    assert "_sincos" in compiled.source or "math.sin" not in compiled.source
    x = 2.0 * rng.normal(size=(200, model.num_states))
    u = 2.0 * rng.normal(size=(200, model.num_inputs))
    x[:5] *= 1e6  # angles beyond TRIG_LIMIT: evaluated again with libm's sin / cos
    expected = model.f(x, u)
    np.testing.assert_allclose(compiled(x, u), expected, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(compiled(x[7], u[7]), expected[7], rtol=1e-13, atol=1e-13)


def test_compiled_sin_and_cos_are_within_two_ulp_of_libm(rng):
    model = Holonomic()  # ẋ = v_x cos θ - v_y sin θ: (1, 0, ·) reads cos θ, (0, -1, ·) sin θ
    theta = np.concatenate(
        [rng.uniform(-4, 4, 4000), rng.uniform(-TRIG_LIMIT, TRIG_LIMIT, 4000), [0.0, np.pi / 4]]
    )
    x = np.column_stack([np.zeros((theta.size, 2)), theta])
    ones = np.ones(theta.size)
    cosine = compile_dynamics(model)(x, np.column_stack([ones, 0 * ones, 0 * ones]))[:, 0]
    sine = compile_dynamics(model)(x, np.column_stack([0 * ones, -ones, 0 * ones]))[:, 0]
    for found, expected in ((sine, np.sin(theta)), (cosine, np.cos(theta))):
        ulp = np.spacing(np.maximum(np.abs(expected), 1e-300))
        assert np.max(np.abs(found - expected) / np.maximum(ulp, np.spacing(0.25))) <= 2.0


def drake_rk4(model, controller, x0, duration, *, sample_period=None):
    """The oracle: ``Plant(model)`` + ``controller(builder, plant)`` (returns the block
    whose state we read) as a Drake Diagram, stepped by classic RK4 at DT on the
    Diagram's own derivatives, its periodic discrete updates applied at the sample times
    before the step, as Drake's Simulator orders them. Returns (plant state, block state)."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(Plant(model))
    block = controller(builder, plant)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    set_plant_state(plant, context, x0)
    steps = round(duration / DT)
    ratio = round(sample_period / DT) if sample_period else 0

    def f(x, t):
        context.SetTime(t)
        context.SetContinuousState(x)
        return diagram.EvalTimeDerivatives(context).CopyToVector()

    for k in range(steps):
        t = k * DT
        context.SetTime(t)
        if ratio and k % ratio == 0:
            update = diagram.EvalUniquePeriodicDiscreteUpdate(context)
            context.get_mutable_discrete_state().SetFrom(update)
        x = context.get_continuous_state_vector().CopyToVector()
        k1 = f(x, t)
        k2 = f(x + 0.5 * DT * k1, t + 0.5 * DT)
        k3 = f(x + 0.5 * DT * k2, t + 0.5 * DT)
        k4 = f(x + DT * k3, t + DT)
        context.SetTime(t + DT)
        context.SetContinuousState(x + DT / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4))
    block_context = block.GetMyContextFromRoot(context)
    state = [block_context.get_continuous_state_vector().CopyToVector()]
    state += [
        block_context.get_discrete_state(i).CopyToVector()
        for i in range(block_context.num_discrete_state_groups())
    ]
    return plant_state(plant, context), np.concatenate(state)


def state_feedback(block, *, hold=None):
    def connect(builder, plant):
        builder.AddSystem(block)
        port = plant.GetOutputPort("state")
        if hold is not None:
            zoh = builder.AddSystem(ZeroOrderHold(hold, plant.model.num_states))
            builder.Connect(port, zoh.get_input_port())
            port = zoh.get_output_port()
        builder.Connect(port, block.GetInputPort("state"))
        builder.Connect(block.GetOutputPort("control"), plant.get_input_port())
        return block

    return connect


def pid(block, c, reference, *, hold=None):
    def connect(builder, plant):
        builder.AddSystem(block)
        measure = builder.AddSystem(MatrixGain(np.atleast_2d(c)))
        source = builder.AddSystem(ConstantVectorSource([reference]))
        builder.Connect(plant.GetOutputPort("state"), measure.get_input_port())
        builder.Connect(measure.get_output_port(), block.GetInputPort("measurement"))
        builder.Connect(source.get_output_port(), block.GetInputPort("reference"))
        port = block.GetOutputPort("control")
        if hold is not None:
            zoh = builder.AddSystem(ZeroOrderHold(hold, 1))
            builder.Connect(port, zoh.get_input_port())
            port = zoh.get_output_port()
        builder.Connect(port, plant.get_input_port())
        return block

    return connect


CASES = {
    # saturated LQR-like feedback on the pendulum, angle wrapped (starts near θ = -π)
    "state-feedback": lambda: (
        Pendulum(),
        StateFeedback(K_PENDULUM, x_ref=UPRIGHT, u_max=3.0, wrap=(0,)),
        None,
        [[np.pi + 0.6, 0.5], [-np.pi - 0.3, -1.0]],
    ),
    "state-feedback-held": lambda: (
        Pendulum(),
        StateFeedback(K_PENDULUM, x_ref=UPRIGHT, u_max=3.0),
        1.0 / 64.0,
        [[np.pi + 0.4, 0.0], [np.pi - 0.2, 1.5]],
    ),
    "pid-clamping": lambda: (
        Pendulum(),
        Pid(PidConfig(kp=30.0, ki=20.0, kd=4.0, u_min=-4.0, u_max=4.0, derivative_filter=0.02)),
        None,
        [[np.pi + 0.5, 0.0], [np.pi - 0.3, 0.4]],
    ),
    "pid-back-calculation-on-error": lambda: (
        DcMotor(),
        Pid(
            PidConfig(
                kp=0.5,
                ki=8.0,
                kd=0.01,
                u_min=-3.0,
                u_max=3.0,
                anti_windup="back-calculation",
                back_calculation_gain=4.0,
                derivative_on="error",
            )
        ),
        None,
        [[0.0], [12.0]],
    ),
    "discrete-pid": lambda: (
        DcMotorCurrent(),
        DiscretePid(
            PidConfig(kp=2.0, ki=15.0, kd=0.05, u_min=-6.0, u_max=6.0, integral_limit=0.2),
            period=1.0 / 64.0,
        ),
        1.0 / 64.0,
        [[0.0, 0.0], [3.0, -0.5]],
    ),
}


def batch_law(block, hold, model):
    if isinstance(block, StateFeedback):
        return StateFeedbackLaw.from_block(block, period=hold)
    return PidLaw.from_block(block, output=0, reference=REFERENCE[type(model).__name__])


REFERENCE = {"Pendulum": np.pi, "DcMotor": 10.0, "DcMotorCurrent": 1.0}


def oracle(model, block, hold, x0, duration):
    if isinstance(block, StateFeedback):
        return drake_rk4(model, state_feedback(block, hold=hold), x0, duration, sample_period=hold)
    c = np.eye(model.num_states)[0]
    connect = pid(block, c, REFERENCE[type(model).__name__], hold=hold)
    return drake_rk4(model, connect, x0, duration, sample_period=hold)


@pytest.mark.parametrize("case", CASES)
def test_batch_laws_give_the_drake_blocks_numbers(case):
    model, block, hold, x0 = CASES[case]()
    law = batch_law(block, hold, model)
    result = simulate_batch(model, law, x0, 1.0, DT)
    assert np.all(result.ok)
    for i, row in enumerate(x0):
        block = CASES[case]()[1]  # a Drake block belongs to one diagram: a fresh one each
        x, z = oracle(model, block, hold, row, 1.0)
        # Same RK4 steps and law on both sides; the model's numpy code against its
        # compiled symbolic form (and K(x - x_op) summed in another order) differ by
        # rounding only.
        np.testing.assert_allclose(result.x[i], x, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(result.controller_state[i], z, rtol=1e-10, atol=1e-10)
        assert np.abs(x - np.asarray(row)).max() > 1e-2  # the loop did something


@pytest.mark.parametrize("case", ["state-feedback", "discrete-pid"])
def test_batch_matches_drakes_simulator_to_the_rk4_error(case):
    """Drake's Simulator has no RK4 in Python: compare with its RK5 at accuracy 1e-12
    (events at the sample times), to within the RK4 truncation error, estimated by the
    batch at DT and DT/2 (Richardson: error(DT) ≈ 16/15 |x_DT − x_DT/2| for a smooth
    loop; a factor 3 covers an order down to 1 at the saturation kinks)."""
    model, block, hold, x0 = CASES[case]()
    law = batch_law(block, hold, model)
    duration = 1.0
    coarse = simulate_batch(model, law, x0, duration, DT).x
    fine = simulate_batch(model, law, x0, duration, DT / 2).x
    for i, row in enumerate(x0):
        block = CASES[case]()[1]  # a Drake block belongs to one diagram: a fresh one each
        builder = DiagramBuilder()
        plant = builder.AddSystem(Plant(model))
        if isinstance(block, StateFeedback):
            state_feedback(block, hold=hold)(builder, plant)
        else:
            pid(block, np.eye(model.num_states)[0], REFERENCE[type(model).__name__], hold=hold)(
                builder, plant
            )
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        set_plant_state(plant, context, row)
        simulator = Simulator(diagram, context)
        ResetIntegratorFromFlags(simulator, "runge_kutta5", 1e-2)
        simulator.get_mutable_integrator().set_target_accuracy(1e-12)
        simulator.AdvanceTo(duration)
        reference = plant_state(plant, context)
        tolerance = 3.0 * np.abs(coarse[i] - fine[i]) + 1e-10
        assert np.all(np.abs(coarse[i] - reference) <= tolerance), (coarse[i], reference)


def test_blow_ups_are_flagged_and_the_other_states_run_on():
    model = Pendulum()
    law = StateFeedbackLaw(-K_PENDULUM, x_op=UPRIGHT)  # destabilising: the gains flipped
    good = StateFeedbackLaw(K_PENDULUM, x_op=UPRIGHT)
    x0 = np.array([[np.pi + 0.1, 0.0], [np.nan, 0.0], [np.pi, 0.0], [50.0, 0.0]])
    result = simulate_batch(model, law, x0, 2.0, DT, bound=20.0, record_every=64)
    assert list(result.status) == [
        BatchStatus.OUT_OF_BOUND,
        BatchStatus.NON_FINITE,
        BatchStatus.OK,  # at the (unstable) equilibrium: stays near it
        BatchStatus.OUT_OF_BOUND,
    ]
    assert 0.0 < result.t_final[0] < 2.0 and result.t_final[1] == result.t_final[3] == 0.0
    assert np.abs(result.x[0]).max() > 20.0  # the state that crossed the bound
    stop = np.searchsorted(result.t, result.t_final[0])
    assert np.all(np.isnan(result.trajectory[0, stop:])) and np.all(
        np.isfinite(result.trajectory[0, :stop])
    )
    np.testing.assert_allclose(result.x[2], UPRIGHT, atol=1e-6)  # sin(π) ≈ 1.2e-16 grows slowly
    # Unbounded: the unstable state runs until its values overflow, then stops NON_FINITE.
    wild = simulate_batch(
        model, StateFeedbackLaw([[-1e150, 0.0]], x_op=UPRIGHT), x0[:1], 2.0, DT, bound=np.inf
    )
    assert wild.status[0] == BatchStatus.NON_FINITE and wild.t_final[0] < 2.0
    # A converging batch, and the helper.
    settled = simulate_batch(model, good, x0[[0, 2]], 4.0, DT)
    assert np.all(settled.converged(UPRIGHT, 1e-6))
    assert not converged([[np.pi + 2 * np.pi, 0.0]], UPRIGHT, 1e-9)[0]
    assert converged([[np.pi + 2 * np.pi, 0.0]], UPRIGHT, 1e-9, wrap=(0,))[0]
    assert not converged([[np.nan, 0.0]], UPRIGHT, 1.0)[0]


def test_results_do_not_depend_on_threads_or_batch_size(rng):
    model = CartPole()
    assert LANES < 700 // 2  # several chunks, spread over the threads
    K = np.array([[-1.0, 40.0, -2.0, 7.0]])
    law = StateFeedbackLaw(K, x_op=[0.0, np.pi, 0.0, 0.0], u_min=-15.0, u_max=15.0)
    x0 = np.column_stack(
        [rng.normal(0, 0.2, 700), np.pi + rng.normal(0, 0.2, 700), np.zeros((700, 2))]
    )
    one = simulate_batch(model, law, x0, 0.5, DT, threads=1, record_every=32)
    two = simulate_batch(model, law, x0, 0.5, DT, threads=2, record_every=32)
    alone = simulate_batch(model, law, x0[577], 0.5, DT, record_every=32)
    np.testing.assert_array_equal(one.x, two.x)
    np.testing.assert_array_equal(one.trajectory, two.trajectory)
    np.testing.assert_array_equal(alone.x[0], one.x[577])  # another chunk, another lane
    np.testing.assert_array_equal(one.trajectory[:, 0], x0)
    np.testing.assert_array_equal(one.trajectory[:, -1], one.x)
    np.testing.assert_allclose(one.t, np.arange(9) * 32 * DT)


def test_angles_beyond_the_fast_reduction_are_simulated_with_libm():
    model = Pendulum()
    law = StateFeedbackLaw(K_PENDULUM, x_op=[4.0e6 * np.pi, 0.0])  # an upright far away
    x0 = [[4.0e6 * np.pi + 0.3, 0.0]]
    assert x0[0][0] > TRIG_LIMIT
    result = simulate_batch(model, law, x0, 0.25, DT, bound=np.inf)
    block = StateFeedback(K_PENDULUM, x_ref=law.x_op)
    expected, _ = drake_rk4(model, state_feedback(block), x0[0], 0.25)
    np.testing.assert_allclose(result.x[0], expected, rtol=1e-12, atol=1e-8)


def test_configuration_errors_are_clear():
    model = Pendulum()
    law = StateFeedbackLaw(K_PENDULUM, x_op=UPRIGHT)
    x0 = np.zeros((3, 2))
    with pytest.raises(
        ValueError, match=r"Incompatible dimensions of K for CartPole; expected \(1, 4\)"
    ):
        simulate_batch(CartPole(), law, np.zeros((1, 4)), 1.0, DT)
    with pytest.raises(ValueError, match="integrates continuous models; DiscreteMotor is discrete"):
        simulate_batch(DiscreteMotor(), StateFeedbackLaw([[1.0]]), [[0.0]], 1.0, DT)
    with pytest.raises(ValueError, match=r"duration \(1.0001\) must be a whole multiple of dt"):
        simulate_batch(model, law, x0, 1.0001, DT)
    with pytest.raises(ValueError, match=r"period \(0.01\) must be a whole multiple of dt"):
        simulate_batch(model, StateFeedbackLaw(K_PENDULUM, period=0.01), x0, 1.0, DT)
    with pytest.raises(ValueError, match="a PID drives one input; Unicycle has 2"):
        simulate_batch(Unicycle(), PidLaw(PidConfig()), np.zeros((1, 3)), 1.0, DT)
    with pytest.raises(ValueError, match=r"output must be a state index in \[0, 2\); found 2"):
        simulate_batch(model, PidLaw(PidConfig(), output=2), x0, 1.0, DT)
    with pytest.raises(
        TypeError, match="law must be a StateFeedbackLaw or a PidLaw; found StateFeedback"
    ):
        simulate_batch(model, StateFeedback(K_PENDULUM), x0, 1.0, DT)
    with pytest.raises(ValueError, match=r"x0 must have shape \(2,\) or \(N, 2\)"):
        simulate_batch(model, law, np.zeros((3, 3)), 1.0, DT)
    with pytest.raises(ValueError, match="record_every must be a positive integer"):
        simulate_batch(model, law, x0, 1.0, DT, record_every=0)
    with pytest.raises(ValueError, match="bound must be > 0"):
        simulate_batch(model, law, x0, 1.0, DT, bound=[1.0, -1.0])
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        simulate_batch(model, law, x0, 1.0, DT, threads=0)
    with pytest.raises(ValueError, match="u_min must be < u_max"):
        StateFeedbackLaw(K_PENDULUM, u_min=1.0, u_max=1.0)
    with pytest.raises(ValueError, match=r"wrap indices must be in \[0, 2\)"):
        StateFeedbackLaw(K_PENDULUM, wrap=(2,))
    with pytest.raises(TypeError, match="config must be a PidConfig"):
        PidLaw({"kp": 1.0})
    with pytest.raises(
        TypeError, match="block must be a Pid or a DiscretePid; found StateFeedback"
    ):
        PidLaw.from_block(StateFeedback(K_PENDULUM), output=0)
    law_from_block = StateFeedbackLaw.from_block(StateFeedback(K_PENDULUM, u_max=2.0, wrap=(0,)))
    np.testing.assert_array_equal(law_from_block.u_min, [-2.0])
    assert law_from_block.wrap == (0,) and law_from_block.period is None
    assert math.isinf(StateFeedbackLaw(K_PENDULUM).u_max[0])
