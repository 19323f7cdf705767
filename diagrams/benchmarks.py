"""``modelfirst bench NAME``: speed figures with a baseline measured in the same run.

Each benchmark returns ``{"rows": [...], "summary": {...}}``; every timing is
a median over repetitions (the machine is small and noisy), and every row
names its baseline so the ratio is meaningful.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.primitives import SymbolicVectorSystem

from diagrams.session import Session
from systems.plants import CartPole, Plant

_BENCHMARKS: dict[str, Callable[[Session], dict]] = {}


def benchmark(name: str):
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


@benchmark("plants")
def bench_plants(session: Session) -> dict:
    """Cart-pole: vectorised dynamics vs per-state LeafSystem calls; simulation rate
    of the Python ``Plant`` vs a C++ ``SymbolicVectorSystem`` of the same dynamics."""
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
    ]
    return {"benchmark": "plants", "rows": rows}
