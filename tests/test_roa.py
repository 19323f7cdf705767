"""Regions of attraction: the SOS certificate against exact basins (ẋ = −x + x³; the
reversed Van der Pol oscillator, whose basin is bounded by its limit cycle), its soundness
on the saturated pendulum (every sample inside converges in simulation of the true loop),
the sampled estimates against closed forms and scipy's Wilson interval, errors."""

from dataclasses import dataclass

import numpy as np
import pytest
import scipy.stats
import shapely
from scipy.integrate import solve_ivp

from modelfirst.analysis.design import lqr
from modelfirst.analysis.linear import linearize
from modelfirst.analysis.roa import (
    RoaSpec,
    basin_report,
    basin_slice,
    certified_roa,
    polynomial_loop,
    ray_halfwidths,
    sampled_fraction,
    validate,
    wilson_interval,
)
from modelfirst.systems.batch import StateFeedbackLaw
from modelfirst.systems.numerics import stack
from modelfirst.systems.plants import Pendulum, Plant
from modelfirst.systems.plants.base import PlantModel


@dataclass(frozen=True)
class _Cubic(PlantModel):
    """ẋ = −x + x³ + u: with u = 0 the basin of 0 is exactly (−1, 1)."""

    state_names = ("x",)
    input_names = ("u",)

    def dynamics(self, x, u):
        return stack(-x[..., 0] + x[..., 0] ** 3 + u[..., 0])


@dataclass(frozen=True)
class _ReversedVanDerPol(PlantModel):
    """ẋ₁ = −x₂, ẋ₂ = x₁ + (x₁² − 1) x₂ + u: the origin is stable and its basin is the
    inside of the (unstable) limit cycle."""

    state_names = ("x1", "x2")
    input_names = ("u",)

    def dynamics(self, x, u):
        x1, x2 = x[..., 0], x[..., 1]
        return stack(-x2, x1 + (x1**2 - 1.0) * x2 + u[..., 0])


def _free(model):
    """No feedback: u = 0 (K = 0, no limits)."""
    return StateFeedbackLaw(np.zeros((1, model.num_states)))


def test_cubic_basin_is_certified_up_to_its_exact_edge():
    model = _Cubic()
    cert = certified_roa(model, _free(model), iterations=0)
    # V = x², V̇ = −2x² + 2x⁴ < −ε x² iff x² < 1 − ε/2: the exact edge, less ε and the
    # bisection's 1 % relative tolerance.
    assert 0.99 <= cert.half_widths[0] <= 1.0


def _limit_cycle():
    """The reversed oscillator's cycle, one period: the forward Van der Pol's stable one
    (time reversal), after the transient, from one upward crossing of x₂ = 0 to the next."""
    f = lambda t, x: [x[1], -x[0] - (x[0] ** 2 - 1.0) * x[1]]  # noqa: E731
    crossing = lambda t, x: x[1]  # noqa: E731
    crossing.direction = 1.0
    sol = solve_ivp(f, (0, 60), [2.0, 0.0], rtol=1e-11, atol=1e-12, events=crossing,
                    dense_output=True)  # fmt: skip
    t0, t1 = sol.t_events[0][-2:]
    return shapely.Polygon(sol.sol(np.linspace(t0, t1, 4000, endpoint=False)).T)


def _exact_level(model, P):
    """For V = xᵀPx, the largest ρ with V̇ < 0 on {0 < V ≤ ρ}: min V over V̇ ≥ 0, on a
    fine polar grid (the SOS level cannot exceed it)."""
    angle, radius = np.meshgrid(np.linspace(0, 2 * np.pi, 1440), np.linspace(1e-3, 4, 2000))
    x = np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1).reshape(-1, 2)
    f = model.dynamics(x, np.zeros((len(x), 1)))
    V = np.einsum("bi,ij,bj->b", x, P, x)
    return V[np.einsum("bi,ij,bj->b", x, P, f) >= 0].min()


def test_van_der_pol_certificate_is_tight_for_its_matrix_and_inside_the_limit_cycle():
    model = _ReversedVanDerPol()
    cert = certified_roa(model, _free(model))
    exact = _exact_level(model, cert.lyapunov_matrix)
    assert 0.97 * exact <= cert.level <= exact  # sound, and the SOS multipliers nearly tight
    cycle = _limit_cycle()
    assert cycle.is_valid
    angles = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    L = np.linalg.cholesky(cert.lyapunov_matrix / cert.level)
    boundary = np.linalg.solve(L.T, np.vstack([np.cos(angles), np.sin(angles)])).T
    np.testing.assert_allclose(cert.value(boundary), cert.level, rtol=1e-9)
    assert cycle.contains(shapely.Polygon(boundary))  # inside the exact basin


def test_alternations_reshape_a_poor_candidate():
    # P0 is a Lyapunov function of the linearisation, but a poorly shaped one: its
    # certified level set is small; the alternations reshape P and every half-width grows.
    model = _ReversedVanDerPol()
    A = np.array([[0.0, -1.0], [1.0, -1.0]])
    P0 = np.array([[1.5, -0.5], [-0.5, 0.6]])
    assert np.linalg.eigvalsh(P0 @ A + A.T @ P0).max() < 0
    cert = certified_roa(model, _free(model), lyapunov=P0)
    assert np.all(cert.half_widths > 1.5 * cert.initial_half_widths)
    assert cert.level <= _exact_level(model, cert.lyapunov_matrix)
    assert cert.iterations >= 2 and len(cert.history) == cert.iterations + 1
    assert _limit_cycle().contains(shapely.points(cert.sample(500, np.random.default_rng(0)))).all()


def _pendulum_loop(u_max):
    model = Pendulum()
    eq = model.upright()
    lin = linearize(Plant(model), eq.x, eq.u)
    K, S = lqr(lin.A(), lin.B(), np.diag([10.0, 1.0]), np.eye(1))
    return model, StateFeedbackLaw(K, eq.x, eq.u, -u_max, u_max, wrap=(0,)), S


def _spec(model, law, S):
    """The true loop simulated 6 s at 1 ms (RK4): converged within 1e-2 of the top."""
    return RoaSpec(model, law, box=[2.0, 6.0], lyapunov=S, duration=6.0, tolerance=1e-2)


def test_saturated_pendulum_certificate_is_sound_and_inside_the_sampled_basin():
    model, law, S = _pendulum_loop(u_max=3.0)
    cert = certified_roa(model, law, lyapunov=S)
    converged = _spec(model, law, S).converged
    check = validate(cert, converged, samples=300, seed=4)
    assert check["validated_samples"] == 300 and check["validation_failures"] == 0
    rays = ray_halfwidths(converged, law.x_op, np.vstack([np.eye(2), -np.eye(2)]), 3.0)
    assert np.all(np.tile(cert.half_widths, 2) <= rays)  # certified ⊂ sampled, each axis
    # The saturation binds inside the certified set (the S-procedure pieces were needed):
    # some of its points ask for more than u_max.
    inside = cert.sample(2000, np.random.default_rng(1))
    raw = law.u_op - (inside - law.x_op) @ law.K.T
    assert np.any(np.abs(raw) > 3.0)


def test_basin_report_is_consistent_and_its_numbers_agree_with_each_other():
    model, law, S = _pendulum_loop(u_max=3.0)
    report = basin_report(_spec(model, law, S), samples=400, seed=2, iterations=2)
    sos, sampled = report["sos"], report["sampled"]
    assert report["consistent"] and sos["validation_failures"] == 0
    assert sos["validated_samples"] == 100
    low, high = sampled["confidence_interval"]
    assert low <= sampled["converged_fraction"] <= high
    arrays = report["arrays"]
    assert arrays["sample_converged"].mean() == sampled["converged_fraction"]
    # Every sampled state inside the certified set converged.
    inside = report["certificate"].contains(arrays["sample_states"])
    assert inside.any() and arrays["sample_converged"][inside].all()
    for side in ("plus", "minus"):
        assert np.all(np.array(sampled["ray_halfwidths"][side]) >= sos["half_widths"])


def test_polynomial_loop_pieces_match_the_model_and_the_saturation():
    model, law, _ = _pendulum_loop(u_max=3.0)
    loop = polynomial_loop(model, law, taylor_degree=5)
    assert [label for *_, label in loop.pieces] == ["within", "u0 at max", "u0 at min"]
    rng = np.random.default_rng(2)
    for dx in rng.uniform(-0.3, 0.3, (20, 2)):
        x = law.x_op + dx
        u = np.clip(law.u_op - law.K @ dx, -3.0, 3.0)
        piece = 0 if abs(u[0]) < 3.0 else (1 if u[0] > 0 else 2)
        f, g, _ = loop.pieces[piece]
        env = dict(zip(loop.x, dx, strict=True))
        assert all(gi.Evaluate(env) >= 0 for gi in g)
        # Taylor to degree 5 of sin: error ≤ |δθ|⁷/7! · g/l.
        taylor = np.array([fi.Evaluate(env) for fi in f])
        np.testing.assert_allclose(taylor, model.dynamics(x, u), atol=2e-6)
    A = (
        linearize(Plant(model), law.x_op, law.u_op).A()
        - linearize(Plant(model), law.x_op, law.u_op).B() @ law.K
    )
    np.testing.assert_allclose(loop.A, A, atol=1e-12)


def test_wilson_interval_matches_scipy_and_sampled_fraction_is_seeded():
    for k, n in [(0, 10), (37, 120), (120, 120), (1, 3)]:
        ci = scipy.stats.binomtest(k, n).proportion_ci(method="wilson")
        np.testing.assert_allclose(wilson_interval(k, n), [ci.low, ci.high], atol=1e-12)
    inside = lambda x: np.linalg.norm(x, axis=1) < 1.0  # noqa: E731
    a = sampled_fraction(inside, [-1, -1], [1, 1], 4000, seed=3)
    b = sampled_fraction(inside, [-1, -1], [1, 1], 4000, seed=3)
    assert a["converged_fraction"] == b["converged_fraction"]
    low, high = a["confidence_interval"]
    assert low < np.pi / 4 < high  # the disc's share of the square


def test_rays_and_slices_find_a_known_boundary():
    # A basin that is the ellipse x² + 4y² < 1: half-widths 1 and 0.5.
    inside = lambda x: x[:, 0] ** 2 + 4 * x[:, 1] ** 2 < 1.0  # noqa: E731
    r = ray_halfwidths(inside, [0.0, 0.0], [[1, 0], [0, 1], [1, 1]], 2.0, steps=20)
    np.testing.assert_allclose(r, [1.0, 0.5, 1 / np.sqrt(2.5)], atol=2.0 / 2**20)
    assert ray_halfwidths(inside, [0.0, 0.0], [[1, 0]], 0.5)[0] == 0.5  # r_max converges
    image = basin_slice(inside, [0.0, 0.0], (0, 1), (1.5, 1.5), resolution=61)
    fraction = image["converged"].mean()
    assert fraction == pytest.approx(np.pi * 0.5 / 9.0, abs=0.02)


def test_samples_are_uniform_in_the_certified_set():
    model, law, S = _pendulum_loop(u_max=3.0)
    cert = certified_roa(model, law, lyapunov=S, iterations=0)
    points = cert.sample(20000, np.random.default_rng(0))
    assert np.all(cert.contains(points))
    ratio = cert.value(points) / cert.level  # uniform in an ellipse: V/ρ ~ U(0, 1)
    assert scipy.stats.kstest(ratio, "uniform").pvalue > 0.01


@pytest.mark.parametrize(
    "make, match",
    [
        (
            lambda: polynomial_loop(_Cubic(), StateFeedbackLaw([[1.0]], [0.0], [0.0], 1.0, 2.0)),
            "strictly inside",
        ),
        (lambda: certified_roa(_Cubic(), _free(_Cubic()), backoff=1.0), "backoff"),
        (lambda: certified_roa(_Cubic(), _free(_Cubic()), iterations=-1), "iterations"),
        (lambda: polynomial_loop(_Cubic(), _free(_Cubic()), taylor_degree=0), "taylor_degree"),
        (  # ẋ = −x + x³ + u with u = 2x: ẋ ≈ x, unstable
            lambda: certified_roa(_Cubic(), StateFeedbackLaw([[-2.0]])),
            "not locally stable",
        ),
        (lambda: polynomial_loop(Pendulum(), _free(_Cubic())), "the model has 2"),
        (  # PA + AᵀP indefinite for A = [[0, −1], [1, −1]]
            lambda: certified_roa(
                _ReversedVanDerPol(), _free(_ReversedVanDerPol()), lyapunov=np.diag([1.0, 10.0])
            ),
            "not a Lyapunov function",
        ),
    ],
)
def test_bad_input_is_rejected(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_analyze_roa_reports_a_consistent_basin_that_drake_confirms(capsys, tmp_path):
    import json

    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from modelfirst.diagrams.cli import main
    from modelfirst.systems.controllers import StateFeedback

    argv = ["analyze", "pendulum-swingup", "--roa", "--samples", "200", "--executor", "serial"]
    assert main([*argv, "--json", "--out", str(tmp_path)]) == 0
    roa = json.loads(capsys.readouterr().out)["roa"]
    sos, sampled = roa["sos"], roa["sampled"]
    assert roa["consistent"] and sos["validation_failures"] == 0
    assert np.array(sos["lyapunov_matrix"]).shape == (2, 2) and sos["x_op"] == [np.pi, 0.0]
    assert sampled["samples"] == 200 and 0 < sampled["converged_fraction"] < 1
    # The θ ray's edge, checked by Drake's Simulator on Plant + the StateFeedback block
    # (an independent integrator): just inside converges, just outside does not.
    edge = sampled["ray_halfwidths"]["plus"][0]
    model, law, _ = _pendulum_loop(u_max=3.0)
    for factor, expected in ((0.97, True), (1.03, False)):
        builder = DiagramBuilder()
        plant = builder.AddSystem(Plant(model))
        block = builder.AddSystem(StateFeedback(law.K, x_ref=law.x_op, u_max=3.0))
        builder.Connect(plant.GetOutputPort("state"), block.GetInputPort("state"))
        builder.Connect(block.GetOutputPort("control"), plant.get_input_port())
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        x0 = [np.pi + factor * edge, 0.0]
        plant.GetMyMutableContextFromRoot(context).SetContinuousState(x0)
        simulator = Simulator(diagram, context)
        simulator.get_mutable_integrator().set_target_accuracy(1e-8)
        simulator.AdvanceTo(10.0)
        x = plant.GetMyContextFromRoot(context).get_continuous_state_vector().CopyToVector()
        error = np.angle(np.exp(1j * (x[0] - np.pi)))
        assert (abs(error) < 0.01 and abs(x[1]) < 0.01) == expected
    assert (tmp_path / "report.html").stat().st_size > 0
