r"""Car-like motion: Dubins and Reeds–Shepp spaces (OMPL) and kinodynamic planning.

* :class:`CarSpace` — SE(2) where the local motion between two poses is the
  shortest Dubins (forward only) or Reeds–Shepp (forward and reverse) curve of
  minimum radius R; it plugs into :func:`modelfirst.planners.sampling.plan`. Motions are
  checked exactly for a disc robot: along the curve the disc moves by its arc
  length, so stepping by the clearance cannot skip an obstacle.
* :func:`plan_kinodynamic` — OMPL control-based RRT/EST/KPIECE with *our*
  plant's dynamics (RK4 of ``model.dynamics``) as the state propagator and
  the plant's input limits as the control space; the result is a control
  sequence that :func:`replay` re-simulates in Drake.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import control as oc

from modelfirst.planners.sampling import SE2Space, seed_once
from modelfirst.systems.numerics import rk4_step
from modelfirst.systems.plants import Ackermann, PlantModel


@dataclass(frozen=True)
class CarSpace(SE2Space):
    """SE(2) with Dubins (``reverse=False``) or Reeds–Shepp (``reverse=True``) motions."""

    radius: float = 1.0
    reverse: bool = False

    def make(self):
        kind = ob.ReedsSheppStateSpace if self.reverse else ob.DubinsStateSpace
        return self.bounded(kind(self.radius))

    def _ompl(self):
        # One OMPL space per CarSpace value, for distances and interpolation.
        cache = _CURVE_SPACES.get(self)
        if cache is None:
            space = self.make()
            cache = _CURVE_SPACES[self] = (
                space,
                space.allocState(),
                space.allocState(),
                space.allocState(),
            )
        return cache

    def distance(self, a, b) -> float:
        space, s1, s2, _ = self._ompl()
        self.write(s1, a)
        self.write(s2, b)
        return float(space.distance(s1, s2))

    def interpolate(self, a, b, ts) -> np.ndarray:
        space, s1, s2, out = self._ompl()
        self.write(s1, a)
        self.write(s2, b)
        points = []
        for t in np.asarray(ts, float):
            space.interpolate(s1, s2, float(t), out)
            points.append(self.read(out))
        return np.array(points).reshape(-1, 3)

    def steps(self, a, b, step: float) -> int:
        return max(1, int(np.ceil(self.distance(a, b) / step)))

    def motion_free(self, checker, a, b, *, tolerance: float = 1e-4) -> bool:
        """Step along the curve by the disc's clearance (it moves at most its arc length)."""
        length = self.distance(a, b)
        t = 0.0
        while True:
            q = self.interpolate(a, b, [t])[0]
            clearance = checker.clearance(q)
            checker.checks += 1
            if clearance <= tolerance:
                return False
            if t >= 1.0 or length == 0.0:
                return True
            t = min(1.0, t + clearance / length)


_CURVE_SPACES: dict = {}


def curve_length(start, goal, *, radius: float, reverse: bool) -> float:
    """Length [m] of the shortest Dubins / Reeds–Shepp curve in free space."""
    space = CarSpace((-1e6, -1e6), (1e6, 1e6), radius=radius, reverse=reverse)
    return space.distance(start, goal)


@dataclass
class KinodynamicResult:
    success: bool
    states: np.ndarray  # (k + 1, 3) planned poses
    controls: np.ndarray  # (k, m) piecewise-constant inputs
    durations: np.ndarray  # (k,) [s]
    planning_time_s: float
    reason: str = ""
    propagations: int = 0  # calls of the state propagator (the iteration count)


KINODYNAMIC_PLANNERS = {"rrt": oc.RRT, "est": oc.EST, "kpiece": oc.KPIECE1}


def plan_kinodynamic(
    model: PlantModel,
    checker,
    start,
    goal,
    *,
    control_low,
    control_high,
    low=(0.0, 0.0),
    high=(10.0, 10.0),
    goal_tolerance: float = 0.3,
    speed_bound: float | None = None,
    step: float = 0.05,
    max_steps: int = 20,
    planner: str = "rrt",
    max_time: float = 5.0,
    max_propagations: int | None = None,
    seed: int = 0,
) -> KinodynamicResult:
    """Plan controls of a planar vehicle (state x, y, θ) with its own dynamics.

    Every propagation integrates ``model.dynamics`` by RK4 over ``step`` [s]
    sub-steps; a control is held for 1..``max_steps`` steps. OMPL checks
    validity at the propagated states only, so the disc is grown by
    ``speed_bound·step/2`` (+1 mm): between two checked states it cannot move
    farther than that, and the continuous motion stays free. ``speed_bound``
    [m/s] defaults to the largest |control[0]| (the speed of a car).

    Budgets: the planner stops at the first solution reaching the goal within
    ``goal_tolerance``, or at ``max_propagations`` calls of the state propagator
    (deterministic for a given seed and call sequence; ``result.propagations``
    says how many were made), or after ``max_time`` [s] of wall clock, whichever
    comes first. With ``max_propagations``, give ``max_time`` generously: it is
    then a safety net, so that the outcome does not depend on the machine's speed.
    """
    if planner not in KINODYNAMIC_PLANNERS:
        raise ValueError(f"unknown planner {planner!r}; valid: {', '.join(KINODYNAMIC_PLANNERS)}")
    seed_once(seed)  # before any OMPL object draws its own seed
    se2 = SE2Space(tuple(low), tuple(high))
    for name, q in (("start", start), ("goal", goal)):
        if checker.collides(np.asarray(q, float)):
            raise ValueError(f"{name} {np.round(q, 4).tolist()} is in collision")
    space = se2.make()
    control_low, control_high = np.asarray(control_low, float), np.asarray(control_high, float)
    if speed_bound is None:
        speed_bound = float(max(abs(control_low[0]), abs(control_high[0])))
    grown = type(checker)(
        checker.radius, checker.obstacles, margin=checker.margin + 0.5 * speed_bound * step + 1e-3
    )
    controls = oc.RealVectorControlSpace(space, model.num_inputs)
    bounds = ob.RealVectorBounds(model.num_inputs)
    for i, (lo, hi) in enumerate(zip(control_low, control_high, strict=True)):
        bounds.setLow(i, float(lo))
        bounds.setHigh(i, float(hi))
    controls.setBounds(bounds)
    setup = oc.SimpleSetup(controls)
    setup.setStateValidityChecker(lambda state: not grown.collides(se2.read(state)))

    propagations = [0]

    def propagate(state, control, duration, result):
        propagations[0] += 1
        u = np.array([control[i] for i in range(model.num_inputs)])
        x = rk4_step(model, se2.read(state), u, duration, max(1, round(duration / step)))
        se2.write(result, x)

    setup.setStatePropagator(propagate)
    si = setup.getSpaceInformation()
    si.setPropagationStepSize(step)
    si.setMinMaxControlDuration(1, max_steps)
    s, g = space.allocState(), space.allocState()
    se2.write(s, start)
    se2.write(g, goal)
    setup.setStartAndGoalStates(s, g, goal_tolerance)
    setup.setPlanner(KINODYNAMIC_PLANNERS[planner](si))
    deadline = time.perf_counter() + max_time

    def stop() -> bool:  # evaluated in this thread by the control planners
        over_budget = max_propagations is not None and propagations[0] >= max_propagations
        return over_budget or time.perf_counter() > deadline

    condition = ob.plannerOrTerminationCondition(
        ob.PlannerTerminationCondition(stop),
        ob.exactSolnPlannerTerminationCondition(setup.getProblemDefinition()),
    )
    clock = time.perf_counter()
    setup.solve(condition)
    elapsed = time.perf_counter() - clock
    if not setup.haveExactSolutionPath():
        empty = np.zeros((0, model.num_inputs))
        return KinodynamicResult(
            False,
            np.zeros((0, 3)),
            empty,
            np.zeros(0),
            elapsed,
            "no exact solution within the budget",
            propagations[0],
        )
    path = setup.getSolutionPath()
    states = np.array([se2.read(path.getState(i)) for i in range(path.getStateCount())])
    inputs = np.array(
        [
            [path.getControl(i)[j] for j in range(model.num_inputs)]
            for i in range(path.getControlCount())
        ]
    )
    durations = np.array([path.getControlDuration(i) for i in range(path.getControlCount())])
    states[:, 2] = np.unwrap(states[:, 2])
    return KinodynamicResult(True, states, inputs, durations, elapsed, "", propagations[0])


def replay(model: PlantModel, result: KinodynamicResult, start, *, session):
    """Re-simulate the planned controls on the Drake plant (zero-order hold).

    Returns (t, poses) logged by Drake at 1/256 s and at the end.
    """
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from modelfirst.systems.simulation import simulate_plant

    breaks = np.concatenate([[0.0], np.cumsum(result.durations)])
    inputs = PiecewisePolynomial.ZeroOrderHold(
        breaks, np.vstack([result.controls, result.controls[-1:]]).T
    )

    def drive(builder, plant):
        source = builder.AddSystem(TrajectorySource(inputs))
        builder.Connect(source.get_output_port(), plant.get_input_port())
        return {}

    logs = simulate_plant(
        model, breaks[-1], session=session, drive=drive, x0=start, logged=("pose",)
    )
    return logs["pose"]


def ackermann_limits(car: Ackermann, v_max: float, reverse: bool):
    """Control box (v, φ) of a car: |φ| ≤ φ_max, 0 ≤ v ≤ v_max (or |v| ≤ v_max)."""
    return np.array([-v_max if reverse else 0.0, -car.steering_max]), np.array(
        [v_max, car.steering_max]
    )
