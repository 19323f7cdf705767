r"""Sampling-based planning with OMPL 2 in configuration space.

Spaces: ``JointSpace(n)`` = SO(2)^n (periodic arm joints, distances modulo 2π),
``BoxSpace(low, high)`` = R^n, ``SE2Space(low, high)``. Planners: RRT,
RRT-Connect, RRT*, Informed RRT*, PRM, PRM*. Validity is a plain Python
callable on numpy configurations; motions are checked by *our* exact
validator (a subclass of OMPL's ``MotionValidator`` calling
``checker.motion_free``), so an edge cannot tunnel through a thin obstacle
whatever OMPL's resolution. Every returned path is simplified (OMPL's
simplifier, then our seeded shortcutting), densified and re-checked state by
state; the count of colliding states is part of the result.

Randomness: OMPL's global seed can be set once per process
(``ompl.util.RNG.setSeed``); :func:`plan` sets it from ``seed`` on first use,
so a CLI invocation with a given seed is reproducible, and successive plans
in one process draw fresh, still deterministic, random streams.

Budgets: ``max_checks``, a count of collision checks (deterministic: for a seed
and a sequence of plans in the process, the outcome does not depend on the
machine's speed), and ``max_time``, a
wall-clock limit [s] (with ``max_checks``, a safety net only). The tree planners
take both through one OMPL termination condition. PRM and PRM* cannot: OMPL's
``PRM::solve`` evaluates its termination condition from a helper thread, where a
Python callable would deadlock on the GIL, and it grows the roadmap in timed
slices. Under ``max_checks`` they are therefore driven here, in the calling
thread: the query's start and goal are added as milestones first, then the
roadmap grows (``growRoadmap``) and expands (``expandRoadmap``) in slices of
checks, 2 : 1 as OMPL's PRM does, and it is queried by Dijkstra on the roadmap's
edges (every edge passed the exact motion check); PRM stops at the first slice
whose roadmap joins start and goal, PRM* spends its whole budget (then the
shortest roadmap path). Without ``max_checks`` they run OMPL's own ``solve``
under the time limit.
"""

from __future__ import annotations

import heapq
import itertools
import time
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from modelfirst.planners.collision import wrap_angles

ou.setLogLevel(ou.LogLevel.LOG_WARN)

PLANNERS = {
    "rrt": og.RRT,
    "rrtconnect": og.RRTConnect,
    "rrtstar": og.RRTstar,
    "informedrrtstar": og.InformedRRTstar,  # R^n and SE(2) only (OMPL's informed sampler)
    "prm": og.PRM,
    "prmstar": og.PRMstar,
}
ROADMAP_PLANNERS = ("prm", "prmstar")
ROADMAP_SLICE = 200  # [checks] of one growRoadmap slice under max_checks (expandRoadmap: half)
_SEED = {"value": None}


class _StraightMotions:
    """Spaces whose local motion is the straight line (with angle wrap where periodic)."""

    def distance(self, a, b) -> float:
        return float(np.linalg.norm(self.difference(a, b)))

    def interpolate(self, a, b, ts) -> np.ndarray:
        a = np.asarray(a, float)
        points = a + np.asarray(ts, float)[:, None] * self.difference(a, b)
        return wrap_angles(points) if isinstance(self, JointSpace) else points

    def steps(self, a, b, step: float) -> int:
        return max(1, int(np.ceil(np.abs(self.difference(a, b)).max() / step)))

    def motion_free(self, checker, a, b) -> bool:
        return checker.motion_free(a, b)


@dataclass(frozen=True)
class JointSpace(_StraightMotions):
    """SO(2)^n: n revolute joints, each angle in (−π, π] with wrap-around."""

    dimension: int

    def make(self):
        space = ob.CompoundStateSpace()
        for _ in range(self.dimension):
            space.addSubspace(ob.SO2StateSpace(), 1.0)
        return space

    def read(self, state) -> np.ndarray:
        return np.array([state[i].value for i in range(self.dimension)])

    def write(self, state, q):
        for i, value in enumerate(wrap_angles(q)):
            state[i].value = float(value)

    def difference(self, a, b):
        return wrap_angles(np.asarray(b) - np.asarray(a))


@dataclass(frozen=True)
class BoxSpace(_StraightMotions):
    """R^n with bounds ``low``, ``high``."""

    low: tuple
    high: tuple

    @property
    def dimension(self) -> int:
        return len(self.low)

    def make(self):
        space = ob.RealVectorStateSpace(self.dimension)
        bounds = ob.RealVectorBounds(self.dimension)
        for i, (lo, hi) in enumerate(zip(self.low, self.high, strict=True)):
            bounds.setLow(i, float(lo))
            bounds.setHigh(i, float(hi))
        space.setBounds(bounds)
        return space

    def read(self, state) -> np.ndarray:
        return np.array([state[i] for i in range(self.dimension)])

    def write(self, state, q):
        for i, value in enumerate(q):
            state[i] = float(value)

    def difference(self, a, b):
        return np.asarray(b, float) - np.asarray(a, float)


@dataclass(frozen=True)
class SE2Space(_StraightMotions):
    """SE(2): (x, y) in the box ``low``–``high`` and a heading θ."""

    low: tuple
    high: tuple
    dimension: int = 3

    def make(self):
        return self.bounded(ob.SE2StateSpace())

    def bounded(self, space):
        """Set the (x, y) box of an SE(2)-like OMPL space; returns it."""
        bounds = ob.RealVectorBounds(2)
        for i in range(2):
            bounds.setLow(i, float(self.low[i]))
            bounds.setHigh(i, float(self.high[i]))
        space.setBounds(bounds)
        return space

    def read(self, state) -> np.ndarray:
        return np.array([state.getX(), state.getY(), state.getYaw()])

    def write(self, state, q):
        state.setX(float(q[0]))
        state.setY(float(q[1]))
        state.setYaw(float(wrap_angles(q[2])))

    def difference(self, a, b):
        d = np.asarray(b, float) - np.asarray(a, float)
        d[2] = wrap_angles(d[2])
        return d


class _ExactMotionValidator(ob.MotionValidator):
    """OMPL motion validator delegating to the checker's exact ``motion_free``."""

    def __init__(self, si, space, checker):
        super().__init__(si)
        self._space, self._checker = space, checker

    def checkMotion(self, s1, s2, *last_valid):
        return self._space.motion_free(self._checker, self._space.read(s1), self._space.read(s2))


@dataclass
class SamplingResult:
    success: bool  # an exact solution was found
    planner: str
    path: np.ndarray  # (k, d) simplified path
    raw_path: np.ndarray  # as returned by the planner
    length: float  # Σ ‖Δq‖ (periodic differences for joints)
    collision_checks: int
    colliding_states_in_densified_path: int
    planning_time_s: float
    tree: tuple = ()  # (vertices (m, d), edges (e, 2)) of the planner's graph
    reason: str = ""


def seed_once(seed: int) -> None:
    """Seed OMPL's global RNG on first use in this process (it cannot be seeded twice)."""
    if _SEED["value"] is None:
        ou.RNG.setSeed(int(seed) + 1)  # OMPL rejects 0
        _SEED["value"] = seed


def path_length(space, path) -> float:
    return float(sum(space.distance(a, b) for a, b in itertools.pairwise(path)))


def shortcut(space, checker, path, *, rounds: int, rng) -> np.ndarray:
    """Random shortcutting: join two random waypoints when the straight motion is free."""
    path = np.array(path, float)
    for _ in range(rounds):
        if len(path) < 3:
            break
        i, j = sorted(rng.choice(len(path), 2, replace=False))
        if j - i < 2:
            continue
        if space.motion_free(checker, path[i], path[j]):
            path = np.vstack([path[: i + 1], path[j:]])
    return path


def plan(
    space,
    checker,
    start,
    goal,
    *,
    planner: str = "rrtconnect",
    max_time: float = 1.0,
    max_checks: int | None = None,
    seed: int = 0,
    shortcut_rounds: int = 50,
    densify_step: float = 0.01,
    planner_range: float | None = None,
) -> SamplingResult:
    """Plan from ``start`` to ``goal`` (configurations) in ``space`` avoiding obstacles.

    Parameters
    ----------
    planner : str
        One of :data:`PLANNERS`.
    max_time : float
        Wall-clock budget [s]. RRT, RRT-Connect and PRM stop at their first solution
        or at it; RRT*, Informed RRT* and PRM* use all of it. With ``max_checks`` it is
        only a safety net: give it generously, so that the outcome never depends on
        the machine's speed.
    max_checks : int or None
        Budget of collision checks (state and motion checks counted by the
        checker): deterministic for a given seed and call sequence. Every planner
        takes it; PRM and PRM* are then driven in slices of checks (module text).
    seed : int
        Seeds OMPL's global RNG on first use in the process, and the shortcutting.

    Raises ``ValueError`` naming the start or goal when it is in collision.
    An unsolved query returns ``success=False`` with a reason.
    """
    if planner not in PLANNERS:
        raise ValueError(f"unknown planner {planner!r}; valid: {', '.join(PLANNERS)}")
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    for name, q in (("start", start), ("goal", goal)):
        if q.shape != (space.dimension,):
            raise ValueError(f"{name} must have shape ({space.dimension},); found {q.shape}")
        low = getattr(space, "low", None)
        if low is not None and not (
            np.all(q[: len(low)] >= low) and np.all(q[: len(low)] <= space.high)
        ):
            raise ValueError(
                f"{name} {np.round(q, 4).tolist()} is outside the space; expected "
                f"{list(low)} <= q <= {list(space.high)}"
            )
        if checker.collides(q):
            raise ValueError(f"{name} {np.round(q, 4).tolist()} is in collision")
    seed_once(seed)
    rng = np.random.default_rng(seed)
    ompl_space = space.make()
    si = ob.SpaceInformation(ompl_space)
    si.setStateValidityChecker(lambda state: not checker.collides(space.read(state)))
    validator = _ExactMotionValidator(si, space, checker)
    si.setMotionValidator(validator)
    si.setup()
    setup = og.SimpleSetup(si)
    s, g = ompl_space.allocState(), ompl_space.allocState()
    space.write(s, start)
    space.write(g, goal)
    setup.setStartAndGoalStates(s, g)
    algorithm = PLANNERS[planner](si)
    if planner_range is not None and hasattr(algorithm, "setRange"):
        algorithm.setRange(planner_range)
    setup.setPlanner(algorithm)
    space.motion_free(checker, start, start)  # compile the checker's kernels before the clock
    checks_before = checker.checks
    deadline = time.perf_counter() + max_time

    def stop() -> bool:
        over_budget = max_checks is not None and checker.checks - checks_before >= max_checks
        return over_budget or time.perf_counter() > deadline

    clock = time.perf_counter()
    if planner in ROADMAP_PLANNERS and max_checks is not None:
        _solve_roadmap_within_checks(
            setup, algorithm, si, space, checker, stop, first_solution=planner == "prm"
        )
    else:
        # PRM evaluates the termination condition from a helper thread: a Python callable
        # there would wait for the GIL held by the planning thread (deadlock at join), so
        # roadmap planners without a check budget get OMPL's own timer only.
        budget = (
            ob.timedPlannerTerminationCondition(max_time)
            if planner in ROADMAP_PLANNERS
            else ob.PlannerTerminationCondition(stop)
        )
        condition = ob.plannerOrTerminationCondition(
            budget, ob.exactSolnPlannerTerminationCondition(setup.getProblemDefinition())
        )
        setup.solve(condition)
    elapsed = time.perf_counter() - clock
    tree = _tree(si, algorithm, space)
    if not setup.haveExactSolutionPath():
        return SamplingResult(
            False,
            planner,
            np.zeros((0, space.dimension)),
            np.zeros((0, space.dimension)),
            np.inf,
            checker.checks - checks_before,
            0,
            elapsed,
            tree,
            "no exact solution within the budget",
        )
    solution = setup.getSolutionPath()
    raw = np.array([space.read(solution.getState(i)) for i in range(solution.getStateCount())])
    og.PathSimplifier(si).simplifyMax(solution)
    simplified = np.array(
        [space.read(solution.getState(i)) for i in range(solution.getStateCount())]
    )
    final = shortcut(space, checker, simplified, rounds=shortcut_rounds, rng=rng)
    checks = checker.checks - checks_before
    colliding = _densified_collisions(space, checker, final, densify_step)
    return SamplingResult(
        True, planner, final, raw, path_length(space, final), checks, colliding, elapsed, tree
    )


def _solve_roadmap_within_checks(setup, algorithm, si, space, checker, stop, *, first_solution):
    """PRM / PRM* under a check budget, single-threaded (module text): add start and goal
    as milestones, grow and expand the roadmap in slices of checks until ``stop()`` (or,
    with ``first_solution``, until start and goal are joined), then put the shortest
    roadmap path in the problem definition as an exact solution."""
    # A solve whose (C++) condition already holds: PRM adds the start and goal milestones
    # (their connections checked here, in this thread), its helper thread returns at once.
    setup.solve(ob.timedPlannerTerminationCondition(0.0))
    grow = True
    while not stop() and not (first_solution and _roadmap_path(si, algorithm, space)):
        slice_end = checker.checks + (ROADMAP_SLICE if grow else ROADMAP_SLICE // 2)
        condition = ob.PlannerTerminationCondition(
            lambda slice_end=slice_end: checker.checks >= slice_end or stop()
        )
        (algorithm.growRoadmapPtc if grow else algorithm.expandRoadmapPtc)(condition)
        grow = not grow
    path = _roadmap_path(si, algorithm, space)
    if path is not None:
        solution = og.PathGeometric(si)
        for state in path:
            solution.append(state)
        setup.getProblemDefinition().addSolutionPath(solution, False, 0.0, algorithm.getName())


def _roadmap_path(si, algorithm, space):
    """The shortest start-to-goal path along the roadmap's edges (Dijkstra, edge length
    ``space.distance``) as a list of OMPL states, or None when they are not joined."""
    data = ob.PlannerData(si)
    algorithm.getPlannerData(data)
    if data.numStartVertices() == 0 or data.numGoalVertices() == 0:
        return None
    n = data.numVertices()
    points = [space.read(data.getVertex(i).getState()) for i in range(n)]
    start, goals = (
        data.getStartIndex(0),
        {data.getGoalIndex(k) for k in range(data.numGoalVertices())},
    )
    best, previous, queue = {start: 0.0}, {}, [(0.0, start)]
    while queue:
        d, i = heapq.heappop(queue)
        if i in goals:
            chain = [i]
            while chain[-1] != start:
                chain.append(previous[chain[-1]])
            return [data.getVertex(j).getState() for j in reversed(chain)]
        if d > best[i]:
            continue
        for j in data.getEdges(i):
            step = d + space.distance(points[i], points[j])
            if step < best.get(j, np.inf):
                best[j], previous[j] = step, i
                heapq.heappush(queue, (step, j))
    return None


def densify(space, path, step: float) -> np.ndarray:
    """Waypoints at most ``step`` apart along the local motions of ``path``."""
    pieces = []
    for a, b in itertools.pairwise(path):
        ts = np.linspace(0.0, 1.0, space.steps(a, b, step) + 1)[:-1]
        pieces.append(space.interpolate(a, b, ts))
    pieces.append(np.asarray(path[-1:], float))
    return np.vstack(pieces)


def _densified_collisions(space, checker, path, step) -> int:
    saved = checker.checks
    count = int(np.count_nonzero(checker.collides(densify(space, path, step))))
    checker.checks = saved  # verification is not part of the planner's budget
    return count


def _tree(si, algorithm, space):
    data = ob.PlannerData(si)
    algorithm.getPlannerData(data)
    vertices = np.array(
        [space.read(data.getVertex(i).getState()) for i in range(data.numVertices())]
    )
    edges = [(i, j) for i in range(data.numVertices()) for j in data.getEdges(i)]
    return vertices.reshape(-1, space.dimension), np.array(edges, int).reshape(-1, 2)
