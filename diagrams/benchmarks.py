"""``modelfirst bench NAME``: speed figures with a baseline measured in the same run.

Each benchmark returns ``{"rows": [...], "summary": {...}}``; every timing is
a median over repetitions (the machine is small and noisy), and every row
names its baseline so the ratio is meaningful.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import SymbolicVectorSystem

from modelfirst.diagrams.catalog import BENCHMARKS
from modelfirst.systems.plants import CartPole, Plant
from modelfirst.systems.simulation import Session

_BENCHMARKS: dict[str, Callable[[Session], dict]] = {}


def benchmark(name: str):
    """Register ``fn(session) -> {"rows": [...]}`` as benchmark ``name`` (one of the
    catalogue's :data:`~modelfirst.diagrams.catalog.BENCHMARKS`)."""
    if name not in BENCHMARKS:
        raise ValueError(f"benchmark {name!r} is not in the catalogue; valid: {list(BENCHMARKS)}")

    def decorate(fn):
        _BENCHMARKS[name] = fn
        return fn

    return decorate


def benchmarks() -> dict[str, Callable[[Session], dict]]:
    return dict(sorted(_BENCHMARKS.items()))


def get_benchmark(name: str):
    if name not in _BENCHMARKS:
        raise ValueError(f"unknown benchmark {name!r}; valid: {', '.join(benchmarks())}")
    return _BENCHMARKS[name]


def median_seconds(fn: Callable[[], object], *, repeat: int) -> float:
    """Median wall time [s] of ``repeat`` calls of ``fn`` (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _simulation_rate(system, x0, t_final=2.0, step=1e-3) -> float:
    """Simulated seconds per wall second, fixed-step RK3 at ``step`` [s]."""
    context = system.CreateDefaultContext()
    system.get_input_port().FixValue(context, [0.0])

    def run():
        context.SetTime(0.0)
        context.SetContinuousState(x0)
        simulator = Simulator(system, context)
        integrator = simulator.get_mutable_integrator()
        integrator.set_fixed_step_mode(True)
        integrator.set_maximum_step_size(step)
        simulator.AdvanceTo(t_final)

    return t_final / median_seconds(run, repeat=3)


def _numpy_lqr_batch(model, K, x_op, u_max, x0, steps: int, dt: float) -> np.ndarray:
    """The baseline of :func:`~modelfirst.systems.batch.simulate_batch`: the same RK4 of
    the same saturated feedback, in plain numpy over the whole batch (``model.dynamics``)."""

    def closed_loop(x):
        return model.dynamics(x, np.clip((x_op - x) @ K.T, -u_max, u_max))

    x = np.array(x0, float)
    for _ in range(steps):
        k1 = closed_loop(x)
        k2 = closed_loop(x + 0.5 * dt * k1)
        k3 = closed_loop(x + 0.5 * dt * k2)
        k4 = closed_loop(x + dt * k3)
        x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def _drake_lqr_rate(model, K, x_op, u_max, x0, t_final: float, step: float) -> float:
    """Closed-loop simulations per wall second, one at a time: ``Plant(model)`` +
    ``StateFeedback`` in Drake's ``Simulator``, fixed-step RK3 (pydrake has no RK4)."""
    from pydrake.systems.framework import DiagramBuilder

    from modelfirst.systems.controllers import StateFeedback
    from modelfirst.systems.plants import set_plant_state

    def run():
        for x in x0:
            builder = DiagramBuilder()
            plant = builder.AddSystem(Plant(model))
            control = builder.AddSystem(StateFeedback(K, x_ref=x_op, u_max=u_max))
            builder.Connect(plant.GetOutputPort("state"), control.GetInputPort("state"))
            builder.Connect(control.GetOutputPort("control"), plant.get_input_port())
            diagram = builder.Build()
            context = diagram.CreateDefaultContext()
            set_plant_state(plant, context, x)
            simulator = Simulator(diagram, context)
            integrator = simulator.get_mutable_integrator()
            integrator.set_fixed_step_mode(True)
            integrator.set_maximum_step_size(step)
            simulator.AdvanceTo(t_final)

    return len(x0) / median_seconds(run, repeat=1)


def _batch_rows(session: Session) -> list[dict]:
    """Pendulum LQR with |u| ≤ u_max, 5 s at 1 ms: compiled batch vs numpy batch vs one
    Drake simulation at a time."""
    from modelfirst.analysis.design import lqr
    from modelfirst.analysis.linear import linearize
    from modelfirst.systems.batch import StateFeedbackLaw, simulate_batch
    from modelfirst.systems.plants import Pendulum

    model = Pendulum()
    upright = model.upright()
    linear = linearize(Plant(model), upright.x, upright.u)
    K, _ = lqr(linear.A(), linear.B(), np.diag([10.0, 1.0]), np.eye(1))
    u_max, duration, dt = 5.0, 5.0, 1e-3
    steps = round(duration / dt)
    law = StateFeedbackLaw(K, x_op=upright.x, u_min=-u_max, u_max=u_max)
    rng = np.random.default_rng(0)
    batch = 20_000
    x0 = np.column_stack([np.pi + rng.uniform(-1.0, 1.0, batch), rng.uniform(-1.0, 1.0, batch)])
    simulate_batch(model, law, x0[:8], dt, dt)  # compile (about a second), not timed
    compiled_s = median_seconds(lambda: simulate_batch(model, law, x0, duration, dt), repeat=3)
    session.progress(0.85, "bench plants")
    result = simulate_batch(model, law, x0, duration, dt)
    small = 2048
    start = time.perf_counter()  # one run: seconds long, nothing to warm up
    numpy_x = _numpy_lqr_batch(model, K, upright.x, u_max, x0[:small], steps, dt)
    numpy_s = time.perf_counter() - start
    session.progress(0.9, "bench plants")
    drake_rate = _drake_lqr_rate(model, K, upright.x, u_max, x0[:2], duration, dt)
    compiled_rate, numpy_rate = batch / compiled_s, small / numpy_s
    case = f"pendulum LQR, |u| ≤ {u_max:g} N·m, 5 s at 1 ms, {batch} initial states"
    return [
        {
            "case": case,
            "ours": "simulate_batch (compiled RK4, numba, every core)",
            "ours_sims_per_s": compiled_rate,
            "baseline": f"the same RK4 in plain numpy ({small} states at once)",
            "baseline_sims_per_s": numpy_rate,
            "speedup": compiled_rate / numpy_rate,
            "max_state_difference": float(np.abs(result.x[:small] - numpy_x).max()),
            "converged_fraction_within_1e-6": float(
                result.converged(upright.x, 1e-6, wrap=(0,)).mean()
            ),
        },
        {
            "case": case,
            "ours": "simulate_batch (compiled RK4, numba, every core)",
            "ours_sims_per_s": compiled_rate,
            "baseline": "Drake Simulator, Plant + StateFeedback, one at a time "
            "(fixed-step RK3: pydrake has no RK4)",
            "baseline_sims_per_s": drake_rate,
            "speedup": compiled_rate / drake_rate,
        },
    ]


@benchmark("plants")
def bench_plants(session: Session) -> dict:
    """Cart-pole: vectorised dynamics vs per-state LeafSystem calls; simulation rate of
    the Python ``Plant`` vs a C++ ``SymbolicVectorSystem`` of the same dynamics and vs
    ``Plant(model, backend="symbolic")``; batch closed-loop simulations of the pendulum."""
    model = CartPole()
    rng = np.random.default_rng(0)
    n = 10_000
    xs, us = rng.normal(size=(n, 4)), rng.normal(size=(n, 1))
    plant = Plant(model)
    context = plant.CreateDefaultContext()
    port = plant.get_input_port()

    def per_state():
        for x, u in zip(xs[:1000], us[:1000], strict=True):
            context.SetContinuousState(x)
            port.FixValue(context, u)
            plant.EvalTimeDerivatives(context)

    batch = median_seconds(lambda: model.f(xs, us), repeat=7) / n
    session.progress(0.3, "bench plants")
    loop = median_seconds(per_state, repeat=5) / 1000
    session.progress(0.6, "bench plants")
    x_sym, u_sym = MakeVectorVariable(4, "x"), MakeVectorVariable(1, "u")
    symbolic = SymbolicVectorSystem(
        state=x_sym, input=u_sym, dynamics=model.dynamics(x_sym, u_sym), output=x_sym
    )
    x0 = np.array([0.0, 0.5, 0.0, 0.0])
    rate_python = _simulation_rate(plant, x0)
    rate_symbolic = _simulation_rate(symbolic, x0)
    rate_backend = _simulation_rate(Plant(model, backend="symbolic"), x0)
    session.progress(0.7, "bench plants")
    cascade = _cascade_rates()
    session.progress(0.8, "bench plants")
    batch_rows = _batch_rows(session)
    session.progress(1.0, "bench plants")
    rows = [
        {
            "case": "cart-pole dynamics, 10k states",
            "ours": "CartPole.f (numpy batch)",
            "ours_us_per_state": batch * 1e6,
            "baseline": "Plant.EvalTimeDerivatives per state",
            "baseline_us_per_state": loop * 1e6,
            "speedup": loop / batch,
        },
        {
            "case": "cart-pole simulation, fixed-step RK3 at 1 ms",
            "ours": "Plant (Python LeafSystem)",
            "ours_sim_s_per_s": rate_python,
            "baseline": "SymbolicVectorSystem (C++) of the same dynamics",
            "baseline_sim_s_per_s": rate_symbolic,
            "ratio": rate_python / rate_symbolic,
        },
        {
            "case": "cart-pole simulation, fixed-step RK3 at 1 ms",
            "ours": 'Plant(model, backend="symbolic") (C++ Diagram, same ports)',
            "ours_sim_s_per_s": rate_backend,
            "baseline": 'Plant(model) (backend="python")',
            "baseline_sim_s_per_s": rate_python,
            "speedup": rate_backend / rate_python,
        },
        {
            "case": "differential drive, wheel-speed PI at 1/1024 s on DC motors, "
            "command held every 1/64 s",
            "ours": "CascadedDiffDrive (one event per command, the inner loop compiled)",
            "ours_sim_s_per_s": cascade[0],
            "baseline": "the same loop in Drake's C++ primitives (ZOH, LinearSystem PI, "
            "Saturation, LinearSystem motors, SymbolicVectorSystem kinematics; RK3 at 1e-6)",
            "baseline_sim_s_per_s": cascade[1],
            "speedup": cascade[0] / cascade[1],
            "max_pose_difference_m": cascade[2],
        },
        *batch_rows,
    ]
    return {"benchmark": "plants", "rows": rows}


def _cpp_cascade(robot, motor, kp=4.9, ki=90.0, voltage_max=12.0, period=1.0 / 1024.0):
    """The baseline of :class:`CascadedDiffDrive`: its loop built from Drake's C++ blocks
    (``command`` in, ``pose`` out)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import (
        LinearSystem,
        MatrixGain,
        Multiplexer,
        Saturation,
        ZeroOrderHold,
    )

    I2 = np.eye(2)
    builder = DiagramBuilder()
    r, width = robot.wheel_radius, robot.track_width
    references = builder.AddSystem(MatrixGain(np.array([[1, -0.5 * width], [1, 0.5 * width]]) / r))
    both = builder.AddSystem(Multiplexer([2, 2]))
    error = builder.AddSystem(MatrixGain(np.hstack([I2, -I2])))
    sample = builder.AddSystem(ZeroOrderHold(period, 2))
    pi = builder.AddSystem(LinearSystem(I2, period * I2, ki * I2, kp * I2, time_period=period))
    limit = builder.AddSystem(Saturation(-voltage_max * np.ones(2), voltage_max * np.ones(2)))
    motors = builder.AddSystem(LinearSystem(-motor.a * I2, motor.b * I2, I2, np.zeros((2, 2))))
    x, u = MakeVectorVariable(3, "x"), MakeVectorVariable(2, "u")
    kinematics = builder.AddSystem(
        SymbolicVectorSystem(
            state=x, input=u, dynamics=replace(robot, input="wheel_speeds").dynamics(x, u), output=x
        )
    )
    chain = [(references, both, 0), (motors, both, 1), (both, error, 0), (error, sample, 0)]
    chain += [(sample, pi, 0), (pi, limit, 0), (limit, motors, 0), (motors, kinematics, 0)]
    for source, sink, index in chain:
        builder.Connect(source.get_output_port(), sink.get_input_port(index))
    builder.ExportInput(references.get_input_port(), "command")
    builder.ExportOutput(kinematics.get_output_port(), "pose")
    return builder.Build()


def _cascade_rates(duration: float = 18.0) -> tuple[float, float, float]:
    """Simulated seconds per wall second of :class:`CascadedDiffDrive` and of
    :func:`_cpp_cascade` under the same varying command (held every 1/64 s), and their
    largest pose difference [m]."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import (
        Adder,
        ConstantVectorSource,
        LogVectorOutput,
        Sine,
        ZeroOrderHold,
    )

    from modelfirst.systems.plants import CascadedDiffDrive, DcMotor, Unicycle

    robot, motor = Unicycle(), DcMotor()
    results = []
    for drive in (CascadedDiffDrive(robot, motor), _cpp_cascade(robot, motor)):
        builder = DiagramBuilder()
        builder.AddSystem(drive)
        wave = builder.AddSystem(Sine([0.2, 1.0], [0.5, 0.7], [0.0, 0.0]))
        bias = builder.AddSystem(ConstantVectorSource([0.25, 0.0]))
        add = builder.AddSystem(Adder(2, 2))
        hold = builder.AddSystem(ZeroOrderHold(1.0 / 64.0, 2))
        builder.Connect(wave.get_output_port(0), add.get_input_port(0))
        builder.Connect(bias.get_output_port(), add.get_input_port(1))
        builder.Connect(add.get_output_port(), hold.get_input_port())
        builder.Connect(hold.get_output_port(), drive.GetInputPort("command"))
        log = LogVectorOutput(drive.GetOutputPort("pose"), builder, 1.0 / 64.0)
        diagram = builder.Build()
        simulator = Simulator(diagram)
        simulator.get_mutable_integrator().set_target_accuracy(1e-6)  # the Session's
        simulator.Initialize()
        start = time.perf_counter()
        simulator.AdvanceTo(duration)
        spent = time.perf_counter() - start
        results.append((duration / spent, log.FindLog(simulator.get_context()).data()))
    (ours, pose), (baseline, pose_cpp) = results
    return ours, baseline, float(np.abs(pose - pose_cpp).max())


def grid_graph(free: np.ndarray, *, diagonal: bool = True):
    """The grid as a scipy sparse graph with A*'s moves (no corner cutting): the oracle."""
    from scipy.sparse import coo_matrix

    rows, cols = free.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    src, dst, weight = [], [], []
    moves = [(0, 1, 1.0), (1, 0, 1.0)] + (
        [(1, 1, np.sqrt(2)), (1, -1, np.sqrt(2))] if diagonal else []
    )
    for di, dj, w in moves:
        a = (slice(0, rows - di), slice(max(0, -dj), cols - max(0, dj)))
        b = (slice(di, rows), slice(max(0, dj), cols + min(0, dj)))
        ok = free[a] & free[b]
        if di and dj:
            ok &= free[(slice(0, rows - di), b[1])] & free[(b[0], a[1])]
        src.append(index[a][ok])
        dst.append(index[b][ok])
        weight.append(np.full(int(ok.sum()), w))
    src, dst, weight = map(np.concatenate, (src, dst, weight))
    n = rows * cols
    graph = coo_matrix((np.r_[weight, weight], (np.r_[src, dst], np.r_[dst, src])), shape=(n, n))
    return graph.tocsr()


def heapq_astar(free: np.ndarray, start, goal) -> float:
    """Textbook pure-Python A* (heapq, octile): the baseline the course would write."""
    import heapq

    rows, cols = free.shape
    g = {start: 0.0}
    heap = [(0.0, start)]
    closed = set()
    gi, gj = goal
    while heap:
        _, node = heapq.heappop(heap)
        if node in closed:
            continue
        if node == goal:
            return g[node]
        closed.add(node)
        i, j = node
        for di, dj, w in (
            (-1, 0, 1.0),
            (1, 0, 1.0),
            (0, -1, 1.0),
            (0, 1, 1.0),
            (-1, -1, 1.4142135623730951),
            (-1, 1, 1.4142135623730951),
            (1, -1, 1.4142135623730951),
            (1, 1, 1.4142135623730951),
        ):
            ni, nj = i + di, j + dj
            if not (0 <= ni < rows and 0 <= nj < cols and free[ni, nj]):
                continue
            if di and dj and not (free[i, nj] and free[ni, j]):
                continue
            cost = g[node] + w
            if cost < g.get((ni, nj), np.inf):
                g[(ni, nj)] = cost
                dx, dy = abs(nj - gj), abs(ni - gi)
                heapq.heappush(
                    heap, (cost + dx + dy + (1.4142135623730951 - 2) * min(dx, dy), (ni, nj))
                )
    return np.inf


def _random_cells(size: int, density: float, *, seed: int):
    from modelfirst.planners.grid import OccupancyGrid

    occupied = np.random.default_rng(seed).random((size, size)) < density
    occupied[0, 0] = occupied[-1, -1] = False
    return OccupancyGrid(occupied, 0.1)


MOBILE_OBSTACLES = dict(
    circles=[(5.0, 5.0, 2.0), (2.0, 7.5, 1.0), (8.0, 8.0, 0.8)],
    polygons=[
        [(6.0, 1.0), (8.5, 1.0), (8.5, 3.5)],
        [(1.0, 2.5), (3.5, 2.5), (3.5, 3.0), (1.0, 3.0)],
    ],
)


def _sampling_rows(session, runs: int, budget: float) -> list[dict]:
    """OMPL-Benchmark-style table: every planner on arm-rrt and a mobile-base map."""
    from types import SimpleNamespace

    from modelfirst.diagrams.registry import get_scenario
    from modelfirst.diagrams.worlds import arm_problem
    from modelfirst.planners.collision import DiscChecker, Obstacles
    from modelfirst.planners.sampling import PLANNERS, BoxSpace, JointSpace, plan

    arm_p = SimpleNamespace(**get_scenario("arm-rrt").resolve({}))
    _, arm_checker = arm_problem(arm_p)
    problems = [
        (
            "arm-rrt (SO(2)²)",
            JointSpace(2),
            arm_checker,
            [arm_p.start_q1, arm_p.start_q2],
            [arm_p.goal_q1, arm_p.goal_q2],
        ),
        (
            "mobile base (R², disc r = 0.2 m)",
            BoxSpace((0.0, 0.0), (10.0, 10.0)),
            DiscChecker(0.2, Obstacles(**MOBILE_OBSTACLES)),
            [1.0, 1.0],
            [9.0, 9.0],
        ),
    ]
    jobs = [
        (pr, name)
        for pr in problems
        for name in PLANNERS
        if not (name == "informedrrtstar" and isinstance(pr[1], JointSpace))
    ]
    rows = []
    for k, ((label, space, checker, start, goal), name) in enumerate(jobs):
        results = [
            plan(space, checker, start, goal, planner=name, max_time=budget, seed=run)
            for run in range(runs)
        ]
        solved = [r for r in results if r.success]
        times = [r.planning_time_s * 1e3 for r in solved]
        rows.append(
            {
                "case": f"{label}: {name}",
                "success_rate": len(solved) / runs,
                "time_median_ms": float(np.median(times)) if times else None,
                "time_min_ms": float(np.min(times)) if times else None,
                "collision_checks_median": float(np.median([r.collision_checks for r in solved]))
                if solved
                else None,
                "path_length_median": float(np.median([r.length for r in solved]))
                if solved
                else None,
                "colliding_states_max": max(
                    (r.colliding_states_in_densified_path for r in solved), default=0
                ),
                "runs": runs,
                "note": "time = whole budget (asymptotically optimal)"
                if name in ("rrtstar", "informedrrtstar", "prmstar")
                else "time to first solution",
            }
        )
        session.progress((k + 1) / len(jobs), "bench planners (sampling)")
    return rows


@benchmark("planners")
def bench_planners(session: Session) -> dict:
    """Grid A* on grid-20, grid-large and a random-cell map against scipy's Dijkstra
    (graph build timed apart) and a pure-Python heapq A*; then OMPL planners on
    arm-rrt and a mobile-base map (success rate, time, checks, length), same run."""
    from scipy.sparse.csgraph import dijkstra

    from modelfirst.diagrams.worlds import grid20_map, large_map
    from modelfirst.planners.grid import astar

    rows = []
    cases = [
        (
            "grid-20 (20×20, inflated 2 cells)",
            grid20_map().inflate(0.2),
            (0.25, 0.25),
            (1.75, 1.75),
            200,
        ),
        (
            "grid-large (1000×1000, 400 circles, inflated 0.3 m)",
            large_map(400, 0, (1.0, 1.0), (99.0, 99.0)).inflate(0.3),
            (1.0, 1.0),
            (99.0, 99.0),
            7,
        ),
        (
            "random cells (1000×1000, 25 % occupied, no inflation)",
            _random_cells(1000, 0.25, seed=0),
            (0.05, 0.05),
            (99.95, 99.95),
            7,
        ),
    ]
    for k, (name, grid, start, goal, repeat) in enumerate(cases):
        ours = astar(grid, start, goal)
        t_ours = median_seconds(
            lambda grid=grid, start=start, goal=goal: astar(grid, start, goal), repeat=repeat
        )
        free = ~grid.occupied
        s, t = grid.world_to_cell(start), grid.world_to_cell(goal)
        t_build = median_seconds(lambda free=free: grid_graph(free), repeat=max(1, repeat // 4))
        graph = grid_graph(free)
        cols = grid.shape[1]
        src, dst = s[0] * cols + s[1], t[0] * cols + t[1]
        t_dijkstra = median_seconds(
            lambda graph=graph, src=src: dijkstra(graph, indices=src), repeat=max(1, repeat // 4)
        )
        oracle = dijkstra(graph, indices=src)[dst] * grid.resolution
        t_heapq = median_seconds(
            lambda free=free, s=s, t=t: heapq_astar(free, s, t), repeat=max(1, min(3, repeat // 2))
        )
        rows.append(
            {
                "case": name,
                "ours": "numba A* (octile)",
                "ours_ms": t_ours * 1e3,
                "expansions": ours.expansions,
                "path_cost_m": ours.cost,
                "oracle_cost_m": float(oracle),
                "baseline": "scipy.sparse.csgraph.dijkstra",
                "baseline_ms": t_dijkstra * 1e3,
                "baseline_graph_build_ms": t_build * 1e3,
                "speedup_vs_dijkstra": t_dijkstra / t_ours,
                "python_heapq_astar_ms": t_heapq * 1e3,
                "speedup_vs_heapq": t_heapq / t_ours,
            }
        )
        session.progress((k + 1) / len(cases), "bench planners (grid)")
    rows += _sampling_rows(session, runs=20, budget=0.1)
    return {"benchmark": "planners", "rows": rows}


def _rebuild_and_solve(mpc, x0, u_prev):
    """The baseline: a fresh MathematicalProgram each step, solved by Drake's default."""
    from pydrake.solvers import MathematicalProgram, Solve

    q, lo, hi = mpc.qp(x0, u_prev=u_prev)
    prog = MathematicalProgram()
    z = prog.NewContinuousVariables(mpc.P.shape[0], "z")
    prog.AddQuadraticCost(mpc.P, q, z, is_convex=True)
    finite = np.isfinite(lo) | np.isfinite(hi)
    prog.AddLinearConstraint(mpc.Aqp[finite], lo[finite], hi[finite], z)
    return mpc.inputs(Solve(prog).GetSolution(z), x0)


# (solver, form) pairs timed by `bench mpc`; "clarabel" is the interior point alone.
MPC_PEERS = (
    ("daqp", "prestabilised"),
    ("daqp", "condensed"),
    ("proxsuite", "sparse"),
    ("osqp", "sparse"),
    ("osqp", "prestabilised"),
    ("admm", "condensed"),
    ("clarabel", "sparse"),
)


@benchmark("mpc")
def bench_mpc(session: Session) -> dict:
    """Cart-pole MPC (|u| ≤ 10 N, |Δu| ≤ 2 N per step, |x| ≤ 1 m soft, dt = 1/64 s) on the
    QPs of one closed-loop run, at N = 10, 30, 100: every solver (persistent workspace,
    warm-started along the run) and the rebuild-the-program baseline on the same QPs;
    median, p99 and max time per step and max |u − u_exact| (u_exact: Clarabel on the
    prestabilised QP, polished to its active set's KKT solution). ``fastest_exact`` names the
    fastest solver within 1e-6 N of the exact input on every step."""
    from modelfirst.analysis.linear import discretize, linearize
    from modelfirst.systems.controllers.mpc import MpcConfig, MpcQp

    model = CartPole()
    eq = model.upright()
    lin = linearize(Plant(model), eq.x, eq.u)
    Ad, Bd = discretize(lin.A(), lin.B(), 1 / 64)
    track = np.array([1.0, np.inf, np.inf, np.inf])
    rows, horizons = [], (10, 30, 100)

    def problem(N, solver, form):
        config = MpcConfig(
            horizon=N,
            Q=np.diag([10.0, 10.0, 1.0, 1.0]),
            R=[[0.1]],
            u_min=eq.u - 10,
            u_max=eq.u + 10,
            du_max=2.0,
            x_min=eq.x - track,
            x_max=eq.x + track,
            solver=solver,
            form=form,
        )
        return MpcQp(Ad, Bd, config, x_op=eq.x, u_op=eq.u)

    for k, N in enumerate(horizons):
        # The QPs of one closed loop (the exact MPC applied), and their exact inputs.
        exact_qp = problem(N, "daqp", "prestabilised")  # well conditioned at every N
        x, u_prev, steps = eq.x + np.array([0.6, 0.3, 1.5, 0.0]), eq.u.copy(), []
        for _ in range(150):
            exact = exact_qp.solve_exact(x, u_prev=u_prev).inputs
            steps.append((x.copy(), u_prev.copy(), exact))
            u_prev = exact[0]
            x = eq.x + Ad @ (x - eq.x) + Bd @ (u_prev - eq.u)
        results = {}
        for solver, form in MPC_PEERS:
            mpc = problem(N, "daqp" if solver == "clarabel" else solver, form)
            times, errors, capped, warm = [], [], 0, None
            for x, u_prev, exact in steps:
                if solver == "clarabel":
                    start = time.perf_counter()
                    inputs = mpc.solve_exact(x, u_prev=u_prev, polish=False).inputs
                    times.append(time.perf_counter() - start)
                else:
                    solution = mpc.solve(x, u_prev=u_prev, warm=warm)
                    times.append(solution.seconds)
                    capped += solution.status != "solved"
                    inputs, warm = solution.inputs, solution.warm
                errors.append(np.inf if inputs is None else float(np.abs(inputs - exact).max()))
            ms = np.array(times) * 1e3
            results[solver, form] = {
                "case": f"cart-pole MPC, N = {N}",
                "solver": solver,
                "form": form,
                "median_ms": float(np.median(ms)),
                "p99_ms": float(np.percentile(ms, 99)),
                "max_ms": float(ms.max()),
                "steps_not_solved": int(capped),
                "max_abs_u_error_vs_exact": float(max(errors)),
            }
        rebuild, sparse_qp = [], problem(N, "daqp", "sparse")
        for x, u_prev, _ in steps[:30]:
            start = time.perf_counter()
            _rebuild_and_solve(sparse_qp, x, u_prev)
            rebuild.append(time.perf_counter() - start)
        baseline = float(np.median(rebuild) * 1e3)
        exact_rows = [r for r in results.values() if r["max_abs_u_error_vs_exact"] <= 1e-6]
        fastest = min(exact_rows, key=lambda r: r["median_ms"]) if exact_rows else None
        for row in results.values():
            row["baseline"] = "rebuild MathematicalProgram + Solve each step (sparse QP)"
            row["baseline_median_ms"] = baseline
            row["speedup_vs_baseline"] = baseline / row["median_ms"]
            row["fastest_exact"] = fastest is not None and row is fastest
            rows.append(row)
        session.progress((k + 1) / len(horizons), "bench mpc")
    return {"benchmark": "mpc", "rows": rows}


def _naive_pursuit(path, pose, lookahead):
    """The textbook step the baseline runs: the nearest point searched over the whole path,
    then the first point ``lookahead`` beyond it, then κ = 2 sin α / L_d."""
    nearest = int(np.argmin(np.hypot(*(path - pose[:2]).T)))
    ahead = np.hypot(*(path[nearest:] - pose[:2]).T) >= lookahead
    carrot = path[nearest + (int(np.argmax(ahead)) if ahead.any() else len(ahead) - 1)]
    alpha = np.arctan2(carrot[1] - pose[1], carrot[0] - pose[0]) - pose[2]
    return 2.0 * np.sin(alpha) / lookahead


def _naive_window(pose, velocity, circles, config, period):
    """PythonRobotics-style dynamic window: one Euler rollout and one distance loop per
    (v, ω) sample, in Python (the baseline of the vectorised evaluation)."""
    v0, w0 = velocity
    best, choice = -np.inf, (0.0, 0.0)
    for v in np.linspace(
        max(config.v_min, v0 - config.a_max * period),
        min(config.v_max, v0 + config.a_max * period),
        config.v_samples,
    ):
        for w in np.linspace(
            max(-config.omega_max, w0 - config.alpha_max * period),
            min(config.omega_max, w0 + config.alpha_max * period),
            config.omega_samples,
        ):
            x, y, theta, clearance = *pose, np.inf
            for _ in range(config.steps):
                theta += w * config.rollout_step
                x += v * np.cos(theta) * config.rollout_step
                y += v * np.sin(theta) * config.rollout_step
                d = np.hypot(circles[:, 0] - x, circles[:, 1] - y) - circles[:, 2]
                clearance = min(clearance, float(d.min()) - config.robot_radius)
            if clearance <= 0.0:
                continue
            score = -np.hypot(10.0 - x, y) + min(clearance, config.clearance_cap) + v
            if score > best:
                best, choice = score, (v, w)
    return choice


@benchmark("safety")
def bench_safety(session: Session) -> dict:
    """Per-step cost of the navigation blocks against a baseline measured in the same run:
    pure pursuit (windowed search) vs the textbook whole-path search; the CBF filter (2
    inputs, 20 circles; the compiled exact QP, and the Drake block's step) vs the same QP
    set up and solved from scratch by OSQP and by Clarabel, with the largest input
    difference; the dynamic window (20 × 20 samples, 1 s horizon, 20 circles) vectorised
    vs a per-sample Python loop; and nav-grid-20's simulated seconds per wall second (the
    whole stack on the 1 kHz cascade, and on the kinematic plant; the simulation alone and
    the whole scenario with its metrics and figures; medians of 5)."""
    import clarabel
    import osqp
    from scipy import sparse

    from modelfirst.diagrams.navigation import navigation_config, run_navigation
    from modelfirst.diagrams.registry import get_scenario
    from modelfirst.diagrams.worlds import grid20_trajectory, grid20_world
    from modelfirst.systems.controllers.dwa import DwaConfig, evaluate_window
    from modelfirst.systems.controllers.pure_pursuit import (
        PurePursuitConfig,
        PurePursuitLaw,
        PursuitPath,
    )
    from modelfirst.systems.safety import CbfConfig, CbfFilter, Obstacles, UnicycleCbf

    rng = np.random.default_rng(0)
    rows = []
    # Pure pursuit along the grid-20 plan sampled every 5 mm.
    trajectory = grid20_trajectory()
    times = np.linspace(trajectory.start_time(), trajectory.end_time(), 200)
    poses = np.array([trajectory.value(t).ravel() for t in times])
    dense = np.array(
        [
            trajectory.value(t).ravel()[:2]
            for t in np.linspace(trajectory.start_time(), trajectory.end_time(), 2000)
        ]
    )
    law = PurePursuitLaw(PurePursuitConfig(use_collision_detection=False), period=1 / 16)
    path = PursuitPath.from_array(dense)
    memory = PurePursuitLaw.initial_memory(path)
    memories = [memory]
    for pose in poses[:-1]:
        memories.append(law.step(path, memories[-1], pose))
    k = iter(range(10**9))

    def ours():
        i = next(k) % len(poses)
        law.step(path, memories[i], poses[i])

    def naive():
        i = next(k) % len(poses)
        _naive_pursuit(dense, poses[i], 0.3)

    ours_us = median_seconds(ours, repeat=2000) * 1e6
    naive_us = median_seconds(naive, repeat=2000) * 1e6
    rows.append(
        {
            "case": "pure pursuit step, grid-20 plan (2000 points)",
            "ours": "PurePursuitLaw.step (search window ahead of the progress)",
            "ours_us": ours_us,
            "baseline": "nearest point and carrot searched over the whole path",
            "baseline_us": naive_us,
            "speedup": naive_us / ours_us,
        }
    )
    session.progress(0.2, "bench safety")
    # CBF filter: 2 inputs, 20 circles around the robot.
    circles = np.column_stack([rng.uniform(-2, 2, (20, 2)), rng.uniform(0.1, 0.3, 20)])
    circles = circles[np.hypot(*circles[:, :2].T) > circles[:, 2] + 0.5]
    circles = np.vstack([circles, [[0.6, 0.05, 0.1]] * (20 - len(circles))])[:20]
    obstacles = Obstacles(circles=circles)
    model = UnicycleCbf(radius=0.15, lookahead=0.05, v_min=-0.5, v_max=0.5, omega_max=2.0)
    cbf = CbfFilter(model, obstacles=obstacles, config=CbfConfig(alpha=2.0))
    states = np.column_stack([rng.uniform(-0.1, 0.1, (200, 2)), rng.uniform(-np.pi, np.pi, 200)])
    commands = np.column_stack([rng.uniform(0, 0.5, 200), rng.uniform(-1, 1, 200)])
    i = iter(range(10**9))

    def filtered():
        j = next(i) % 200
        return cbf.filter(states[j], commands[j])

    ours_us = median_seconds(filtered, repeat=2000) * 1e6

    def osqp_solve(P, q, A, lo, hi):
        solver = osqp.OSQP()
        # No polishing: OSQP prints a line to stdout for every polished solve.
        solver.setup(
            sparse.csc_matrix(P),
            q,
            sparse.csc_matrix(A),
            lo,
            hi,
            verbose=False,
            eps_abs=1e-9,
            eps_rel=1e-9,
        )
        return solver.solve().x

    def clarabel_solve(P, q, A, lo, hi):
        finite_lo, finite_hi = np.isfinite(lo), np.isfinite(hi)
        G = sparse.csc_matrix(np.vstack([A[finite_hi], -A[finite_lo]]))
        h = np.concatenate([hi[finite_hi], -lo[finite_lo]])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        solver = clarabel.DefaultSolver(
            sparse.csc_matrix(np.triu(P)), q, G, h, [clarabel.NonnegativeConeT(len(h))], settings
        )
        return np.array(solver.solve().x)

    peers, errors = {}, {"osqp": 0.0, "clarabel": 0.0}
    for name, solve in (("osqp", osqp_solve), ("clarabel", clarabel_solve)):
        spent = []
        for j in range(100):
            data = cbf.qp_data(states[j], commands[j])
            start = time.perf_counter()
            u = solve(*data)
            spent.append(time.perf_counter() - start)
            errors[name] = max(
                errors[name],
                float(np.abs(u - cbf.filter(states[j], commands[j]).safe_command).max()),
            )
        peers[name] = float(np.median(spent) * 1e6)
    for name in ("osqp", "clarabel"):
        rows.append(
            {
                "case": "CBF filter step, unicycle, 2 inputs, 20 circles",
                "ours": "CbfFilter.filter (rows + exact 2-input QP, compiled)",
                "ours_us": ours_us,
                "baseline": f"the same QP set up and solved by {name} from scratch",
                "baseline_us": peers[name],
                "speedup": peers[name] / ours_us,
                "max_abs_u_difference": errors[name],
            }
        )
    session.progress(0.5, "bench safety")
    # Dynamic window: 20 × 20 samples, 1 s horizon, 20 circles.
    config = DwaConfig(v_max=0.5, robot_radius=0.15)
    dwa_circles = np.column_stack(
        [rng.uniform(0.5, 4.0, 20), rng.uniform(-1.5, 1.5, 20), rng.uniform(0.1, 0.2, 20)]
    )
    dwa_obstacles = Obstacles(circles=dwa_circles)
    pose, velocity = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0])

    def window():
        evaluate_window(config, pose, velocity, 1 / 16, goal=(10.0, 0.0), obstacles=dwa_obstacles)

    ours_ms = median_seconds(window, repeat=100) * 1e3
    naive_ms = (
        median_seconds(lambda: _naive_window(pose, velocity, dwa_circles, config, 1 / 16), repeat=3)
        * 1e3
    )
    rows.append(
        {
            "case": "DWA step, 20 × 20 samples, 1 s horizon, 20 circles",
            "ours": "evaluate_window (vectorised rollouts, exact arcs)",
            "ours_ms": ours_ms,
            "baseline": "per-sample Euler rollout and distance loop in Python",
            "baseline_ms": naive_ms,
            "speedup": naive_ms / ours_ms,
        }
    )
    session.progress(0.7, "bench safety")
    scenario = get_scenario("nav-grid-20")
    world = grid20_world()
    for plant in ("cascade", "kinematic"):
        p = SimpleNamespace(**scenario.resolve({"plant": plant}))
        config = navigation_config(p)
        simulating, whole = [], []
        for _ in range(5):
            start = time.perf_counter()
            run_navigation(
                world, config, session.quiet(), plant=plant, duration=p.duration, label="nav"
            )
            simulating.append(time.perf_counter() - start)
            start = time.perf_counter()
            _, result = scenario.run({"plant": plant}, session=session.quiet())
            whole.append(time.perf_counter() - start)
        simulated = result.metrics["duration_s"]
        for what, spent in (
            ("build and simulate the stack to the goal", simulating),
            ("the scenario: build, simulate, metrics, figures", whole),
        ):
            rows.append(
                {
                    "case": f"nav-grid-20, {plant} plant",
                    "ours": what,
                    "sim_s": simulated,
                    "wall_s": float(np.median(spent)),
                    "real_time_factor": simulated / float(np.median(spent)),
                }
            )
    session.progress(1.0, "bench safety")
    return {"benchmark": "safety", "rows": rows}


def _drake_roa(loop, S) -> tuple[float, np.ndarray]:
    """Drake's ``RegionOfAttraction`` on the loop's unsaturated Taylor piece with the fixed
    candidate δxᵀSδx: (seconds, half-widths of {V ≤ 1} along each axis)."""
    from pydrake.systems.analysis import RegionOfAttraction, RegionOfAttractionOptions

    f, _, _ = loop.pieces[0]
    system = SymbolicVectorSystem(state=loop.x, dynamics=f)
    options = RegionOfAttractionOptions()
    with np.errstate(invalid="ignore"):  # numpy's flags on object arrays mean nothing here
        options.lyapunov_candidate = loop.x @ S @ loop.x
    options.state_variables = loop.x
    start = time.perf_counter()
    V = RegionOfAttraction(system, system.CreateDefaultContext(), options)
    spent = time.perf_counter() - start
    widths = []
    for i in range(len(loop.x)):  # V is quadratic: V(t eᵢ) = V(eᵢ) t²
        at = {v: float(k == i) for k, v in enumerate(loop.x)}
        widths.append(1.0 / np.sqrt(V.Evaluate(at)))
    return spent, np.array(widths)


@benchmark("roa")
def bench_roa(session: Session) -> dict:
    """Regions of attraction of the saturated LQR on the cart-pole (|u| ≤ 10 N, Q = I,
    R = 1; ``cartpole-lqr``) and the pendulum (|u| ≤ 3 N m; ``pendulum-swingup``'s catch):
    our SOS level of the fixed LQR candidate, with the saturation pieces, and after the
    alternations, against Drake's ``RegionOfAttraction`` with the same fixed candidate on
    the unsaturated Taylor loop, measured in the same run; the certified θ half-width
    against the sampled one (bisection along +θ with ``simulate_batch``)."""
    from modelfirst.analysis.design import lqr
    from modelfirst.analysis.linear import linearize
    from modelfirst.analysis.roa import RoaSpec, certified_roa, polynomial_loop, ray_halfwidths
    from modelfirst.systems.batch import StateFeedbackLaw
    from modelfirst.systems.plants import Pendulum

    rows = []
    cases = [
        (Pendulum(), np.diag([10.0, 1.0]), 3.0, 0, 0.01),
        (CartPole(), np.eye(4), 10.0, 1, [np.inf, 0.05, np.inf, 0.1]),
    ]
    for k, (model, Q, u_max, theta, tolerance) in enumerate(cases):
        eq = model.upright()
        linear = linearize(Plant(model), eq.x, eq.u)
        K, S = lqr(linear.A(), linear.B(), Q, np.eye(1))
        law = StateFeedbackLaw(K, eq.x, eq.u, -u_max, u_max, wrap=(theta,))
        drake_s, drake_widths = _drake_roa(
            polynomial_loop(model, StateFeedbackLaw(K, eq.x, eq.u)), S
        )
        start = time.perf_counter()
        fixed = certified_roa(model, law, lyapunov=S, iterations=0)
        fixed_s = time.perf_counter() - start
        grown = certified_roa(model, law, lyapunov=S)
        spec = RoaSpec(model, law, box=np.full(len(eq.x), 1.0), lyapunov=S, tolerance=tolerance)
        direction = np.eye(len(eq.x))[theta : theta + 1]
        sampled = float(ray_halfwidths(spec.converged, eq.x, direction, 1.5)[0])
        rows.append(
            {
                "case": f"{type(model).__name__} LQR, |u| ≤ {u_max:g}: θ half-width certified",
                "ours": "fixed LQR candidate, saturation pieces (S-procedure), bisection",
                "ours_s": fixed_s,
                "ours_theta_rad": float(fixed.half_widths[theta]),
                "alternations": grown.iterations,
                "alternated_s": grown.sos_time_s,
                "alternated_theta_rad": float(grown.half_widths[theta]),
                "sampled_theta_rad": sampled,
                "certified_over_sampled": float(grown.half_widths[theta]) / sampled,
                "baseline": "Drake RegionOfAttraction, the same fixed candidate, no saturation",
                "baseline_s": drake_s,
                "baseline_theta_rad": float(drake_widths[theta]),
            }
        )
        session.progress((k + 1) / len(cases), "bench roa")
    return {"benchmark": "roa", "rows": rows}


@benchmark("hw")
def bench_hw(session: Session) -> dict:
    """The bridge's own cost per step (receive update + COMMAND_LONG and setpoint
    publishes, with the session's .tlog) with the simulated board streaming, in the paced
    100 Hz loop and back to back (hot); how long a setpoint waits for the link's writer
    thread; the loop's period jitter; and, measured in the same run, the pymavlink round
    trip on loopback and the jitter of the same pacer driving nothing but a probe (what
    the machine allows)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource
    from pymavlink import mavutil

    from modelfirst.diagrams.commands import start_simulated_board
    from modelfirst.hw.bridge import RoverBridge
    from modelfirst.hw.link import MavlinkLink, free_udp_port
    from modelfirst.hw.probe import StepTimer, WallClockProbe, jitter_stats
    from modelfirst.hw.protocol import M

    # 1. The pymavlink round trip (its own encode, send, parse): a heartbeat out, a
    #    COMMAND_ACK back, 1 kHz pacing.
    port = free_udp_port()
    echo = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=1, dialect="ardupilotmega"
    )
    client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", dialect="ardupilotmega")
    trips = []
    for k in range(600):
        start = time.perf_counter()
        client.mav.heartbeat_send(6, 8, 0, 0, 4)
        while echo.recv_msg() is None:
            pass
        echo.mav.command_ack_send(0, 0)
        while client.recv_msg() is None:
            pass
        trips.append(time.perf_counter() - start)
        while time.perf_counter() - start < 1e-3:
            pass
        if k % 100 == 0:
            session.progress(0.3 * k / 600, "bench hw")
    echo.close()
    client.close()

    # 2. The bridge's cost per 100 Hz step against a streaming board, timed inside
    #    the real-time Simulator by the bridge's step timer.
    timer = StepTimer()
    setpoint_id = M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
    to_wire = []  # (queued, written) [s] of each setpoint, from the link's writer thread

    def written(frame, queued, wrote):
        if int.from_bytes(frame[7:10], "little") == setpoint_id:
            to_wire.append((queued, wrote))

    board, url = start_simulated_board("rover")  # its own process, as in `modelfirst hw`
    tlog = tempfile.TemporaryDirectory()  # a session logs everything: so does the benchmark
    link = MavlinkLink(url, log=Path(tlog.name) / "bench.tlog", on_written=written)
    bridge = RoverBridge(link, setpoint_rate=100.0, step_timer=timer)
    builder = DiagramBuilder()
    builder.AddSystem(bridge)
    command = builder.AddSystem(ConstantVectorSource([0.2, 0.1]))
    builder.Connect(command.get_output_port(), bridge.GetInputPort("command"))
    stamps: list = []
    builder.AddSystem(WallClockProbe(stamps, period=0.01))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    try:
        # The same pacer with nothing but a probe, the board running: the machine's jitter.
        bare_stamps: list = []
        bare = DiagramBuilder()
        bare.AddSystem(WallClockProbe(bare_stamps, period=0.01))
        bare = bare.Build()
        session.quiet().simulate(bare, bare.CreateDefaultContext(), 3.0, realtime=0.01)
        bridge_context = bridge.GetMyContextFromRoot(context)
        paced_session = Session(  # idle as `modelfirst hw` sets it; a progress bar
            progress_stream=session.progress_stream, idle=lambda root: bridge.idle(bridge_context)
        )
        paced_session.simulate(diagram, context, 10.0, realtime=0.01, label="bench hw: paced loop")
        paced_end = time.perf_counter()
        paced, paced_stamps = len(timer.costs["receive"]), len(stamps)
        # 3. The same steps back to back (unpaced, 2 s of simulated time): the hot cost.
        Simulator(diagram, context).AdvanceTo(12.0)
    finally:
        board.terminate()
        board.wait(timeout=10)
        bridge.link.close()
        tlog.cleanup()
    session.progress(1.0, "bench hw")

    costs = timer.step_costs(steps=slice(300, paced)) * 1e6  # after the handshake (3 s)
    hot = timer.step_costs(steps=slice(paced, None)) * 1e6
    jitter = jitter_stats(stamps[300:paced_stamps], 0.01)
    bare_jitter = jitter_stats(bare_stamps, 0.01)
    waits = np.array([wrote - queued for queued, wrote in to_wire if queued < paced_end]) * 1e6
    return {
        "benchmark": "hw",
        "rows": [
            {
                "case": "rover bridge, 100 Hz, simulated board on loopback",
                "bridge_step_median_us": float(np.median(costs)),
                "bridge_step_p99_us": float(np.percentile(costs, 99)),
                "bridge_step_hot_median_us": float(np.median(hot)),
                "setpoint_to_wire_median_us": float(np.median(waits)),
                "setpoint_to_wire_p99_us": float(np.percentile(waits, 99)),
                **jitter,
                "bare_pacer_jitter_median_ms": bare_jitter["jitter_median_ms"],
                "bare_pacer_jitter_p99_ms": bare_jitter["jitter_p99_ms"],
                "baseline": "pymavlink round trip on loopback (heartbeat → ack), 1 kHz",
                "round_trip_median_us": float(np.median(trips) * 1e6),
                "round_trip_p99_us": float(np.percentile(trips, 99) * 1e6),
            }
        ],
    }


@benchmark("cli")
def bench_cli(session: Session) -> dict:
    """Start-up of ``modelfirst --help`` and ``modelfirst list`` (the catalogue, no Drake)
    against ``python -c "import pydrake.systems.framework"`` and a bare interpreter, each a
    fresh process, medians of 9 runs."""
    import subprocess
    import sys

    console = str(Path(sys.executable).with_name("modelfirst"))
    commands = {
        "modelfirst --help": [console, "--help"],
        "modelfirst list": [console, "list"],
        "modelfirst list --json": [console, "list", "--json"],
        "import pydrake.systems.framework": [
            sys.executable,
            "-c",
            "import pydrake.systems.framework",
        ],
        "python -c pass": [sys.executable, "-c", "pass"],
    }
    medians = {}
    for k, (case, command) in enumerate(commands.items()):
        medians[case] = median_seconds(
            lambda command=command: subprocess.run(command, capture_output=True, check=True),
            repeat=9,
        )
        session.progress((k + 1) / len(commands), "bench cli")
    drake = medians["import pydrake.systems.framework"]
    rows = [
        {
            "case": case,
            "median_ms": medians[case] * 1e3,
            "baseline": "import pydrake.systems.framework (fresh process)",
            "baseline_median_ms": drake * 1e3,
            "ratio": medians[case] / drake,
        }
        for case in ("modelfirst --help", "modelfirst list", "modelfirst list --json")
    ]
    rows.append({"case": "python -c pass", "median_ms": medians["python -c pass"] * 1e3})
    return {"benchmark": "cli", "rows": rows}
