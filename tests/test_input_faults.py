"""No silent substitution: a Plant counts the non-finite inputs it replaced (issue 13, §4).

A controller emitting NaN on chosen samples drives a continuous and a discrete plant:
the count equals a hand count of the faulty steps, the state is exactly the one under
the safe input, a fault-free run reports 0, and scenarios report the sum.
"""

import json

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.symbolic import Expression, Variable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from modelfirst.analysis.linear import linearize
from modelfirst.diagrams import registry
from modelfirst.systems.plants import DiscreteMotor, DoubleIntegrator, Pendulum, Plant, Plant_
from modelfirst.systems.simulation import Session, feedback, simulate_plant

H = 1.0 / 64.0  # [s] the controllers' sample period (exact in binary)
K = np.array([[1.0, 1.5]])  # a stabilising gain of the double integrator


class HeldFeedback(LeafSystem):
    """``u_k = −K x(t_k)`` sampled at ``t_k = k H`` and held until ``t_{k+1}`` (discrete
    state, so a simulator step never straddles a change); on the samples ``faulty`` the
    held value is ``fill``: NaN for the fault, the plant's safe input for the oracle."""

    def __init__(self, faulty=(), fill=np.nan):
        super().__init__()
        self.faulty, self.fill = frozenset(faulty), fill
        self._x = self.DeclareVectorInputPort("state", 2)
        self._u = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(H, 0.0, self._sample)
        self.DeclareStateOutputPort("control", self._u)

    def _sample(self, context, discrete_state):
        k = round(context.get_time() / H)
        u = [self.fill] if k in self.faulty else -K @ self._x.Eval(context)
        discrete_state.get_mutable_vector(self._u).SetFromVector(u)


class TimedFeedback(LeafSystem):
    """``u(t) = kp (r − x(t))``, no state and no delay: a discrete plant's update at
    ``t_k`` reads sample ``k``; ``fill`` on the samples ``faulty``."""

    def __init__(self, faulty=(), fill=np.nan, kp=0.5, reference=10.0):
        super().__init__()
        self.faulty, self.fill, self.kp, self.reference = frozenset(faulty), fill, kp, reference
        self._x = self.DeclareVectorInputPort("state", 1)
        self.DeclareVectorOutputPort("control", 1, self._calc)

    def _calc(self, context, output):
        k = int(np.floor(context.get_time() / H + 1e-9))
        x = self._x.Eval(context)[0]
        output.SetFromVector([self.fill if k in self.faulty else self.kp * (self.reference - x)])


def _loop(controller, *, count=True):
    builder = DiagramBuilder()
    plant = builder.AddSystem(Plant(DoubleIntegrator(), count_input_faults=count))
    block = builder.AddSystem(controller)
    builder.Connect(plant.GetOutputPort("state"), block.GetInputPort("state"))
    builder.Connect(block.GetOutputPort("control"), plant.get_input_port())
    logger = LogVectorOutput(plant.GetOutputPort("state"), builder, H / 2)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant.GetMyMutableContextFromRoot(context).SetContinuousState([1.0, 0.0])
    return diagram, plant, logger, context


def _run(controller, t_final, *, count=True, fixed_step=None, chunks=10):
    """Simulate the double-integrator loop; returns (input_faults, states, simulator,
    step end times). ``fixed_step`` [s]: RK3 in fixed-step mode, else error-controlled
    at the Session's accuracy (1e-6)."""
    diagram, plant, logger, context = _loop(controller, count=count)
    simulator = Simulator(diagram, context)
    integrator = simulator.get_mutable_integrator()
    if fixed_step is not None:
        integrator.set_fixed_step_mode(True)
        integrator.set_maximum_step_size(fixed_step)
    else:
        integrator.set_target_accuracy(1e-6)
    ends = []
    simulator.set_monitor(lambda root: ends.append(root.get_time()) or None)
    simulator.Initialize()
    for k in range(1, chunks + 1):
        simulator.AdvanceTo(t_final * k / chunks)
    diagram.ForcedPublish(context)
    faults = None
    if count:
        faults = plant.GetOutputPort("input_faults").Eval(plant.GetMyContextFromRoot(context))[0]
    return faults, logger.FindLog(context).data(), simulator, np.array(ends[1:])  # [0]: init


FAULTY = {0, 3, 4, 10, 19}  # samples with a NaN command; 19 is the last one simulated
N = 20  # samples simulated: t_final = N H


def test_continuous_plant_counts_every_faulty_step_and_applies_the_safe_input():
    # Fixed steps of H/2 (the logger's period too): exactly two simulator steps per
    # sample, so the hand count is 2 × 5 faulty samples (the last one counted by the
    # port, its per-step check still pending at the end).
    faults, states, simulator, _ = _run(HeldFeedback(FAULTY), N * H, fixed_step=H / 2)
    assert simulator.get_num_steps_taken() == 2 * N
    assert faults == 2 * len(FAULTY)
    # Oracle: the same loop with the safe input (0) on those samples — the same states,
    # bit for bit; it has no fault.
    safe = DoubleIntegrator().safe_input()[0]
    oracle_faults, oracle, _, _ = _run(HeldFeedback(FAULTY, fill=safe), N * H, fixed_step=H / 2)
    np.testing.assert_array_equal(states, oracle)
    assert oracle_faults == 0
    assert np.all(np.isfinite(states))


def test_continuous_plant_counts_per_simulator_step_under_error_control():
    faults, states, _, ends = _run(HeldFeedback(FAULTY), N * H)
    # Oracle: the steps (monitor) whose end lies in a faulty sample (k H, (k + 1) H].
    samples = np.ceil(ends / H - 1e-9) - 1
    assert faults == np.isin(samples, list(FAULTY)).sum() > len(FAULTY)  # sample 0: 5 steps
    _, oracle, _, _ = _run(HeldFeedback(FAULTY, fill=0.0), N * H)
    np.testing.assert_array_equal(states, oracle)


def test_counting_changes_neither_the_trajectory_nor_the_steps():
    """Fault-free, error-controlled: the counting plant and the plain one take the same
    steps and derivative evaluations and log the same states, bit for bit; count 0."""
    faults, counted, with_counter, _ = _run(HeldFeedback(), 1.0)
    _, plain, without, _ = _run(HeldFeedback(), 1.0, count=False)
    np.testing.assert_array_equal(counted, plain)
    assert faults == 0
    assert with_counter.get_num_steps_taken() == without.get_num_steps_taken()
    assert (
        with_counter.get_integrator().get_num_derivative_evaluations()
        == without.get_integrator().get_num_derivative_evaluations()
    )


def test_discrete_plant_counts_every_faulty_update_through_the_session():
    motor = DiscreteMotor()
    assert motor.period == H
    steps = 32
    # The updates at t_0 .. t_31 run; the one at t_final = t_32 is still pending (the
    # count moves with the state): 4 of the 5 faulty samples are counted.
    faulty = {0, 5, 6, 31, 32}

    def run(controller, session):
        return simulate_plant(
            motor,
            steps * H,
            session=session,
            drive=feedback(controller, controller_input="state", log_control=False),
            logged=("state", "input_faults"),
            log_period=H,
        )

    session = Session()
    logs = run(TimedFeedback(faulty), session)
    _, count = logs["input_faults"]
    assert count[-1, 0] == 4  # the final forced publish
    assert session.input_faults.count == 4 and session.input_faults.counted == 1
    # Logged at t_k (k = 0 .. 32), before the update at t_k: the updates before t_k.
    expected = [sum(j < k for j in faulty) for k in range(steps + 1)]
    np.testing.assert_array_equal(count[: steps + 1, 0], expected)
    oracle_session = Session()
    oracle = run(TimedFeedback(faulty, fill=motor.safe_input()[0]), oracle_session)
    np.testing.assert_array_equal(logs["state"][1], oracle["state"][1])
    assert oracle_session.input_faults.count == 0 and oracle_session.input_faults.counted == 1


def test_a_quiet_session_and_a_continued_context_add_to_one_tally():
    session = Session()
    diagram, plant, _, context = _loop(HeldFeedback(FAULTY))
    session.quiet().simulate(diagram, context, 10 * H, steps=1)
    first = session.input_faults.count
    session.simulate(diagram, context, N * H, steps=1)  # continues the same context
    assert session.input_faults.counted == 2 and session.input_faults.uncounted == 0
    # The tally is what the plant counted over [0, N H], the first run not twice.
    port = plant.GetOutputPort("input_faults")
    assert (
        0 < first < session.input_faults.count == port.Eval(plant.GetMyContextFromRoot(context))[0]
    )
    plain = Session()
    diagram, _, _, context = _loop(HeldFeedback(FAULTY), count=False)
    plain.simulate(diagram, context, N * H, steps=1)
    assert (plain.input_faults.counted, plain.input_faults.uncounted) == (0, 1)


def test_scalar_conversion_keeps_the_port_and_never_counts():
    for model in (Pendulum(), DiscreteMotor()):
        plant = Plant(model, count_input_faults=True)
        assert plant.counts_input_faults and plant.HasOutputPort("input_faults")
        autodiff = plant.ToAutoDiffXd()
        assert type(autodiff) is Plant_[AutoDiffXd] and autodiff.counts_input_faults
        context = autodiff.CreateDefaultContext()
        autodiff.get_input_port().FixValue(
            context, np.full(model.num_inputs, AutoDiffXd(np.nan, [1.0]))
        )
        assert autodiff.GetOutputPort("input_faults").Eval(context)[0].value() == 0.0
        if model.period is not None:  # an update with the AutoDiffXd NaN: not counted
            update = autodiff.EvalUniquePeriodicDiscreteUpdate(context)
            assert update.get_vector(1).GetAtIndex(0).value() == 0.0
        symbolic = plant.ToSymbolic()
        assert type(symbolic) is Plant_[Expression]
        context = symbolic.CreateDefaultContext()
        symbolic.get_input_port().FixValue(context, [Variable("u")])
        assert symbolic.GetOutputPort("input_faults").Eval(context)[0].Evaluate() == 0.0
    # The default plant has neither the port nor the counter, and linearises.
    plant = Plant(Pendulum())
    assert not plant.counts_input_faults and not plant.HasOutputPort("input_faults")
    eq = Pendulum().upright()
    assert linearize(plant, eq.x, eq.u).A().shape == (2, 2)
    with pytest.raises(TypeError, match="count_input_faults must be a bool; found str"):
        Plant(Pendulum(), count_input_faults="yes")


def test_a_discrete_update_with_a_nan_input_applies_the_safe_input_and_counts_one():
    plant = Plant(DiscreteMotor(), count_input_faults=True)
    context = plant.CreateDefaultContext()
    context.SetDiscreteState(0, [10.0])
    plant.get_input_port().FixValue(context, [np.nan])
    update = plant.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_array_equal(update.get_vector(0).CopyToVector(), [0.98 * 10.0])  # u = 0
    np.testing.assert_array_equal(update.get_vector(1).CopyToVector(), [1.0])


def test_scenarios_report_input_faults():
    # The registry adds the metric (an int, so the JSON of `modelfirst run` has 0, not 0.0).
    _, result = registry.get_scenario("motor-step").run()
    assert json.loads(json.dumps(result.metrics))["input_faults"] == 0
    assert type(result.metrics["input_faults"]) is int
    # A source and a logger, no plant: the metric is absent, not a claimed 0.
    assert "input_faults" not in registry.get_scenario("trapezoid-profile").run()[1].metrics


def test_a_nan_emitting_controller_does_not_pass_a_scenario_silently(monkeypatch):
    scenario = registry.get_scenario("motor-step")
    loop = scenario.loop  # imports the module (registers the real scenario) first
    required = dict.fromkeys(scenario.metrics, 0.0)

    def nan_loop(p, session):
        simulate_plant(
            DoubleIntegrator(),
            N * H,
            session=session.quiet(),  # an inner search: still in the scenario's tally
            drive=feedback(HeldFeedback(FAULTY), controller_input="state"),
            x0=[1.0, 0.0],
        )
        return registry.ScenarioResult(dict(required))

    alone = Session()
    nan_loop(None, alone)
    assert alone.input_faults.count >= len(FAULTY)  # per step: see the tests above
    monkeypatch.setitem(registry._IMPLEMENTATIONS, "motor-step", (nan_loop, loop))
    _, result = scenario.run()
    assert result.metrics["input_faults"] == alone.input_faults.count

    def plain_plant(p, session):
        diagram, _, _, context = _loop(HeldFeedback(), count=False)
        session.simulate(diagram, context, H)
        return registry.ScenarioResult(dict(required))

    monkeypatch.setitem(registry._IMPLEMENTATIONS, "motor-step", (plain_plant, loop))
    assert "input_faults" not in scenario.run()[1].metrics  # a plant that cannot count

    def claims(p, session):
        return registry.ScenarioResult({**required, "input_faults": 0})

    monkeypatch.setitem(registry._IMPLEMENTATIONS, "motor-step", (claims, loop))
    with pytest.raises(RuntimeError, match="reports 'input_faults' itself"):
        scenario.run()


def test_a_symbolic_backend_plant_is_tallied_as_uncounted():
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from modelfirst.systems.plants import Pendulum, Plant
    from modelfirst.systems.simulation import Session

    builder = DiagramBuilder()
    plant = builder.AddSystem(Plant(Pendulum(), backend="symbolic"))
    source = builder.AddSystem(ConstantVectorSource([float("nan")]))
    builder.Connect(source.get_output_port(), plant.get_input_port())
    diagram = builder.Build()
    session = Session()
    session.simulate(diagram, diagram.CreateDefaultContext(), 0.1, steps=1)
    faults = session.input_faults
    assert (faults.counted, faults.uncounted, faults.count) == (0, 1, 0)
