"""CBF safety filter: rows against hand-derived ones, the QP against closed forms and
Clarabel (random problems, feasible and infeasible), forward invariance of closed loops
checked with shapely distances (unicycle, planar double integrator and a car with a speed
state under high-order CBFs, Ackermann car, a moving obstacle, an occupancy grid), bad input,
errors."""

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp
import shapely
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from modelfirst.systems.controllers.state_feedback import StateFeedback
from modelfirst.systems.controllers.waypoints import WaypointFollower
from modelfirst.systems.plants import Ackermann, LinearPlant, Plant, Unicycle
from modelfirst.systems.safety.cbf import (
    AckermannCbf,
    AckermannHocbf,
    CbfConfig,
    CbfFilter,
    CbfStatus,
    DoubleIntegratorCbf,
    SafetyFilter,
    UnicycleCbf,
    solve_cbf_qp,
)
from modelfirst.systems.safety.geometry import GridDistance, MovingObstacleSource, Obstacles

# Obstacles slightly off the straight line y = 0 from (0, 0) to the goal (4, 0).
OBSTACLES = Obstacles(
    circles=[(1.0, 0.12, 0.25), (2.0, -0.15, 0.2)],
    polygons=(np.array([[2.8, 0.0], [3.2, 0.1], [3.2, 0.5], [2.8, 0.5]]),),
)
SHAPES = [shapely.Point(x, y).buffer(r, quad_segs=512) for x, y, r in OBSTACLES.circles] + [
    shapely.Polygon(p) for p in OBSTACLES.polygons
]
# buffer() inscribes its polygon: the exact circle is at most r (1 − cos(π/2048)) closer.
SHAPE_TOL = 1e-6


def _clearance(points):
    """Distance [m] of each point (N, 2) to the nearest obstacle (shapely; 0 inside)."""
    pts = shapely.points(points)
    return np.min([shapely.distance(pts, shape) for shape in SHAPES], axis=0)


def _clarabel(P, q, G, h, zero_rows=0):
    """min ½xᵀPx + qᵀx s.t. G x ≤ h (first ``zero_rows`` rows as equalities)."""
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    settings.tol_ktratio = 1e-8
    cones = [clarabel.NonnegativeConeT(len(h) - zero_rows)]
    if zero_rows:
        cones.insert(0, clarabel.ZeroConeT(zero_rows))
    result = clarabel.DefaultSolver(
        sp.csc_matrix(np.triu(P)), np.asarray(q, float), sp.csc_matrix(G), h, cones, settings
    ).solve()
    assert str(result.status) == "Solved", result.status
    return np.array(result.x)


def _brute_force_projection(W, u0, R, c, tol):
    """argmin (u − u0)ᵀW(u − u0) over R u ≤ c + tol: every candidate (u0, the projection on
    each row's line, every pairwise intersection), the closest feasible one."""
    Winv = np.linalg.inv(W)
    candidates = [u0]
    for r, ci in zip(R, c, strict=True):
        candidates.append(u0 - (r @ u0 - ci) / (r @ Winv @ r) * (Winv @ r))
    for i in range(len(R)):
        for j in range(i + 1, len(R)):
            M = R[[i, j]]
            if abs(np.linalg.det(M)) > 1e-12:
                candidates.append(np.linalg.solve(M, c[[i, j]]))
    candidates = np.array(candidates)
    feasible = np.all(candidates @ R.T <= c + tol, axis=1)
    cost = np.einsum("ni,ij,nj->n", candidates - u0, W, candidates - u0)
    return candidates[feasible][np.argmin(cost[feasible])]


def _box_rows(lower, upper):
    return np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]]), np.array(
        [upper[0], -lower[0], upper[1], -lower[1]]
    )


# --- structure ---------------------------------------------------------------------------


@pytest.mark.parametrize("period", [None, 1 / 64])
def test_ports_sizes_and_feedthrough(period):
    block = SafetyFilter(
        UnicycleCbf(), obstacles=OBSTACLES, max_moving=2, config=CbfConfig(), period=period
    )
    inputs = {block.get_input_port(i).get_name(): block.get_input_port(i).size() for i in range(3)}
    assert inputs == {"state": 3, "command": 2, "obstacles": 10}
    outputs = {
        block.get_output_port(i).get_name(): block.get_output_port(i).size() for i in range(5)
    }
    assert outputs == {"safe_command": 2, "status": 1, "min_barrier": 1, "active": 5, "slack": 1}
    command = block.GetInputPort("command").get_index()
    safe = block.GetOutputPort("safe_command").get_index()
    assert block.HasDirectFeedthrough(command, safe) == (period is None)
    assert SafetyFilter(DoubleIntegratorCbf()).GetInputPort("state").size() == 4
    assert SafetyFilter(UnicycleCbf()).num_input_ports() == 2  # no obstacles port


def test_sampled_filter_holds_its_output_between_samples():
    obstacles = Obstacles(circles=[(1.0, 0.0, 0.3)])
    block = SafetyFilter(UnicycleCbf(), obstacles=obstacles, period=1 / 64)
    context = block.CreateDefaultContext()
    block.GetInputPort("state").FixValue(context, [0.0, 0.0, 0.0])
    block.GetInputPort("command").FixValue(context, [0.8, 0.0])
    assert block.GetOutputPort("status").Eval(context)[0] == CbfStatus.INVALID_INPUT  # no sample
    simulator = Simulator(block, context)
    simulator.AdvanceTo(1 / 128)
    first = block.GetOutputPort("safe_command").Eval(context).copy()
    expected = CbfFilter(UnicycleCbf(), obstacles=obstacles).filter([0, 0, 0], [0.8, 0.0])
    np.testing.assert_array_equal(first, expected.safe_command)
    block.GetInputPort("command").FixValue(context, [0.1, 0.0])  # safe: PASS at the next sample
    simulator.AdvanceTo(1 / 64 - 1 / 1024)
    np.testing.assert_array_equal(block.GetOutputPort("safe_command").Eval(context), first)
    simulator.AdvanceTo(1 / 64 + 1 / 1024)
    np.testing.assert_array_equal(block.GetOutputPort("safe_command").Eval(context), [0.1, 0.0])
    assert block.GetOutputPort("status").Eval(context)[0] == CbfStatus.PASS


# --- rows and the QP against closed forms ------------------------------------------------


def test_single_circle_row_and_projection_match_the_hand_derivation():
    radius, look, gamma = 0.1, 0.2, 1.5
    W = np.array([[1.0, 0.1], [0.1, 0.2]])
    model = UnicycleCbf(radius=radius, lookahead=look, v_max=1.0, omega_max=3.0)
    centre, r = np.array([0.8, 0.3]), 0.2
    cbf = CbfFilter(
        model,
        obstacles=Obstacles(circles=[(*centre, r)]),
        config=CbfConfig(alpha=gamma, weights=W),
    )
    x = np.array([0.0, 0.0, 0.3])
    theta = x[2]
    p = x[:2] + look * np.array([np.cos(theta), np.sin(theta)])
    n = (p - centre) / np.linalg.norm(p - centre)
    h = np.linalg.norm(p - centre) - r - radius - look
    a = np.array(
        [
            n[0] * np.cos(theta) + n[1] * np.sin(theta),
            -look * n[0] * np.sin(theta) + look * n[1] * np.cos(theta),
        ]
    )
    rows = cbf.rows(x[None])
    np.testing.assert_allclose(rows.h[0, 0], h, rtol=0, atol=1e-14)
    np.testing.assert_allclose(rows.a[0, 0], a, rtol=0, atol=1e-14)
    np.testing.assert_allclose(rows.b[0, 0], -gamma * h, rtol=0, atol=1e-14)
    u_nom = np.array([0.6, 0.4])
    assert a @ u_nom < -gamma * h  # the nominal violates the row
    Winv_a = np.linalg.solve(W, a)
    lam = (-gamma * h - a @ u_nom) / (a @ Winv_a)
    expected = u_nom + lam * Winv_a
    assert np.all(np.abs(expected) < [1.0, 3.0])  # the box is inactive
    out = cbf.filter(x, u_nom)
    np.testing.assert_allclose(out.safe_command, expected, rtol=0, atol=1e-12)
    assert out.status == CbfStatus.ACTIVE and out.active.tolist() == [True] and out.slack == 0
    assert out.min_barrier == pytest.approx(h, abs=1e-14)
    safe = cbf.filter(x, [0.05, 0.0])  # a slow command is left alone, bit for bit
    assert safe.status == CbfStatus.PASS and safe.active.tolist() == [False]
    np.testing.assert_array_equal(safe.safe_command, [0.05, 0.0])


def _random_qp(rng):
    K = int(rng.integers(1, 21))
    lower, upper = -rng.uniform(0.1, 2.0, 2), rng.uniform(0.1, 2.0, 2)
    M = rng.normal(size=(2, 2))
    W = M @ M.T + 0.05 * np.eye(2)
    A = rng.normal(size=(K, 2))
    u_nom = rng.normal(size=2) * 1.5
    inside = rng.uniform(lower, upper)  # a point of the box (and of the hard rows)
    H = int(rng.integers(0, 3))
    G = rng.normal(size=(H, 2))
    g = G @ inside + rng.uniform(0.0, 0.5, H)
    if rng.random() < 0.6:  # feasible by construction: every row holds at `inside`
        b = A @ inside - rng.exponential(0.5, K)
        if rng.random() < 0.3:
            u_nom = inside + rng.normal(0, 0.01, 2)  # mostly a nominal input that passes
    else:
        b = A @ inside + rng.normal(0.3, 0.6, K)
    return W, u_nom, A, b, G, g, lower, upper


def test_random_qps_match_clarabel_and_infeasible_ones_report_the_minimal_slack():
    rng = np.random.default_rng(20261212)
    statuses = []
    for _ in range(200):
        W, u_nom, A, b, G, g, lower, upper = _random_qp(rng)
        target = rng.uniform(lower, upper)
        sol = solve_cbf_qp(W, u_nom, A, b, lower, upper, G=G, g=g, target=target)
        statuses.append(sol.status)
        box_R, box_c = _box_rows(lower, upper)
        hard_R, hard_c = np.vstack([G, box_R]), np.concatenate([g, box_c])
        if sol.status != CbfStatus.RELAXED:
            x = _clarabel(2 * W, -2 * W @ u_nom, np.vstack([-A, hard_R]), np.r_[-b, hard_c])
            np.testing.assert_allclose(sol.u, x, rtol=0, atol=1e-7)
            cost = (sol.u - u_nom) @ W @ (sol.u - u_nom)
            assert cost == pytest.approx((x - u_nom) @ W @ (x - u_nom), abs=1e-7)
            if sol.status == CbfStatus.PASS:
                np.testing.assert_array_equal(sol.u, u_nom)
            binding = np.abs(A @ sol.u - b) <= 1e-7 * (1 + np.abs(b))
            np.testing.assert_array_equal(sol.active, binding)
            continue
        # Minimal violation: min s s.t. A u ≥ b − s, hard rows, s ≥ 0 (an LP in (u, s)).
        K, nh = len(b), len(hard_c)
        G_lp = np.vstack([np.c_[-A, -np.ones(K)], np.c_[hard_R, np.zeros(nh)], [[0.0, 0.0, -1.0]]])
        lp = _clarabel(np.zeros((3, 3)), [0.0, 0.0, 1.0], G_lp, np.r_[-b, hard_c, 0.0])
        assert sol.slack > 0
        assert sol.slack == pytest.approx(lp[2], abs=1e-7)
        assert np.all(A @ sol.u >= b - sol.slack - 1e-7)
        assert np.all(hard_R @ sol.u <= hard_c + 1e-9)
        # Among the inputs reaching that slack (widened by 1e-9 as the filter does: the set
        # may be a point or a segment), the closest to the target, by brute force.
        widened = sol.slack + 1e-9 * (1 + sol.slack)
        relaxed = _brute_force_projection(
            W, target, np.vstack([-A, hard_R]), np.r_[-b + widened, hard_c], tol=1e-10
        )
        cost = (sol.u - target) @ W @ (sol.u - target)
        assert cost == pytest.approx((relaxed - target) @ W @ (relaxed - target), abs=1e-6)
    counts = np.bincount(statuses, minlength=3)
    assert counts.min() >= 20, counts  # every branch exercised: pass, active, relaxed


def test_infeasible_unicycle_reports_relaxed_with_the_closed_form_slack():
    # Obstacle behind the robot, inside the margin: the row asks v ≥ γ|h| > v_max.
    gamma, v_max = 20.0, 0.5
    model = UnicycleCbf(radius=0.1, lookahead=0.05, v_max=v_max)
    cbf = CbfFilter(
        model, obstacles=Obstacles(circles=[(-0.15, 0.0, 0.1)]), config=CbfConfig(alpha=gamma)
    )
    out = cbf.filter([0.0, 0.0, 0.0], [0.0, 0.7])
    h = (0.05 + 0.15) - 0.1 - 0.15
    assert out.status == CbfStatus.RELAXED
    assert out.min_barrier == pytest.approx(h, abs=1e-14)
    assert out.slack == pytest.approx(-gamma * h - v_max, abs=1e-9)
    np.testing.assert_allclose(out.safe_command, [v_max, 0.0], atol=1e-8)  # ω: the brake's
    assert out.active.tolist() == [True]


def test_infeasible_double_integrator_brakes_at_full_deceleration():
    # Head-on at speed w towards a circle ahead: ∇d = (−1, 0), κ = 0, the HOCBF row is
    # −a_x ≥ (γ₁ + γ) w − γ γ₁ h, beyond a_max: slack = that − a_max.
    g1, g2, a_max, w = 1.0, 2.0, 1.0, 1.5
    model = DoubleIntegratorCbf(radius=0.1, a_max=a_max)
    cbf = CbfFilter(
        model,
        obstacles=Obstacles(circles=[(1.0, 0.0, 0.3)]),
        config=CbfConfig(alpha=g2, alpha1=g1),
    )
    out = cbf.filter([0.0, 0.0, w, 0.0], [0.5, 0.2])
    h = 1.0 - 0.3 - 0.1
    assert out.status == CbfStatus.RELAXED
    assert out.slack == pytest.approx((g1 + g2) * w - g2 * g1 * h - a_max, abs=1e-9)
    np.testing.assert_allclose(out.safe_command, [-a_max, 0.0], atol=1e-8)


def test_hocbf_row_matches_the_hand_derivation_with_a_moving_circle():
    g1, g2 = 0.8, 1.7
    cbf = CbfFilter(
        DoubleIntegratorCbf(radius=0.1), max_moving=2, config=CbfConfig(alpha=g2, alpha1=g1)
    )
    x = np.array([0.2, -0.1, 0.4, 0.3])
    rows_in = np.array([[1.0, 0.5, 0.25, -0.2, 0.1], [0.0, 0.0, 0.0, 0.0, 0.0]])  # slot 2 empty
    rows = cbf.rows(x[None], rows_in.ravel())
    c, r, v_o = rows_in[0, :2], rows_in[0, 2], rows_in[0, 3:]
    rho = np.linalg.norm(x[:2] - c)
    n = (x[:2] - c) / rho
    h = rho - r - 0.1
    v_rel = x[2:] - v_o
    h_dot = n @ v_rel
    kappa = (v_rel @ v_rel - h_dot**2) / rho  # v_relᵀ (I − n nᵀ) v_rel / ρ
    np.testing.assert_allclose(rows.a[0, 0], n, atol=1e-14)
    np.testing.assert_allclose(
        rows.b[0, 0], -kappa - g1 * h_dot - g2 * (h_dot + g1 * h), atol=1e-13
    )
    assert rows.present[0].tolist() == [True, False] and rows.b[0, 1] == -np.inf
    assert rows.h[0, 1] == np.inf
    # κ against a finite difference of d along the relative motion: d̈ = ∇d·a + κ.
    d = lambda t: np.linalg.norm(x[:2] + t * x[2:] - (c + t * v_o)) - r  # noqa: E731
    step = 1e-4
    assert (d(step) - 2 * d(0) + d(-step)) / step**2 == pytest.approx(kappa, rel=1e-6)


@pytest.mark.parametrize(
    "model",
    [UnicycleCbf(), AckermannCbf(), AckermannHocbf(), DoubleIntegratorCbf()],
    ids=lambda m: type(m).__name__,
)
def test_compiled_rows_equal_the_numpy_rows_and_batch_equals_scalar(model):
    rng = np.random.default_rng(7)
    occupied = np.zeros((40, 40), bool)
    occupied[10:15, 20:30] = True
    obstacles = Obstacles(
        circles=np.c_[rng.uniform(-3, 3, (5, 2)), rng.uniform(0.1, 0.5, 5)],
        polygons=(
            np.array([[1.0, -2.0], [2.0, -2.0], [2.0, -1.0], [1.0, -1.0]]),
            np.array(
                [[-2.5, 0.0], [-1.0, 0.0], [-1.0, 2.0], [-1.5, 2.0], [-1.5, 0.5], [-2.5, 0.5]]
            ),
        ),
        segments=[((0.0, 1.0), (2.0, 1.0))],
    )
    common = dict(obstacles=obstacles, grid=GridDistance(occupied, 0.1, (-2, -2)), max_moving=2)
    fused = CbfFilter(model, config=CbfConfig(alpha=1.3, alpha1=0.7), **common)
    generic = CbfFilter(  # the same linear α as callables: the numpy path
        model,
        config=CbfConfig(
            alpha=lambda h: 1.3 * h,
            alpha1=lambda h: 0.7 * h,
            alpha1_derivative=lambda h: 0 * h + 0.7,
        ),
        **common,
    )
    B = 300
    states = rng.uniform(-3, 3, (B, model.state_size))
    commands = rng.uniform(-1, 1, (B, 2))
    moving = np.tile([0.5, 0.5, 0.3, 0.2, -0.1, 0, 0, 0, 0, 0], (B, 1))
    moving[:, 0] += rng.normal(size=B)
    a = fused.filter_batch(states, commands, moving)
    b = generic.filter_batch(states, commands, moving)
    np.testing.assert_allclose(a.safe_command, b.safe_command, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.slack, b.slack, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_allclose(a.min_barrier, b.min_barrier, rtol=0, atol=1e-14)
    assert len(set(a.status.tolist())) >= 2
    for i in range(0, B, 15):
        one = fused.filter(states[i], commands[i], moving[i])
        np.testing.assert_array_equal(one.safe_command, a.safe_command[i])
        assert one.status == a.status[i] and one.slack == a.slack[i]
        np.testing.assert_array_equal(one.active, a.active[i])


def test_qp_data_solved_by_clarabel_gives_the_ackermann_filter_output():
    car = Ackermann()
    model = AckermannCbf(car=car, radius=0.1, lookahead=0.15)
    cbf = CbfFilter(model, obstacles=OBSTACLES, config=CbfConfig(alpha=1.0, weights=(1, 0.05)))
    x, command = np.array([0.3, 0.0, 0.1]), np.array([0.5, -0.3])
    out = cbf.filter(x, command)
    assert out.status == CbfStatus.ACTIVE
    v, phi = out.safe_command
    assert 0 < v < 0.5 and phi == -car.steering_max  # slowed down, steering at its limit
    P, q, A, lower, upper = cbf.qp_data(x, command)
    finite_hi, finite_lo = np.isfinite(upper), np.isfinite(lower)
    G = np.vstack([A[finite_hi], -A[finite_lo]])
    h = np.r_[upper[finite_hi], -lower[finite_lo]]
    u = _clarabel(P, q, G, h)
    np.testing.assert_allclose([v, v * np.tan(phi) / car.wheelbase], u, rtol=0, atol=1e-7)


def _rk4(f, x, u, dt):
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + f(x + dt * k3, u))


@pytest.mark.parametrize(
    "obstacles, distance",
    [
        (Obstacles(circles=[(1.0, 0.4, 0.3)]), lambda p: np.hypot(p[0] - 1.0, p[1] - 0.4) - 0.3),
        # A square's face x = 1 (the nearest feature for these states): d = 1 − x.
        (
            Obstacles(polygons=(np.array([[1.0, -2.0], [3.0, -2.0], [3.0, 2.0], [1.0, 2.0]]),)),
            lambda p: 1.0 - p[0],
        ),
    ],
    ids=["circle", "polygon-face"],
)
def test_car_hocbf_row_is_the_derivative_of_psi1_along_the_car(obstacles, distance):
    # ψ₁ = ḣ + γ₁ h along the true car (Ackermann, speed state): the row a·u ≥ b is
    # ψ̇₁ + γ₂ ψ₁ ≥ 0, so a·u − b = ψ̇₁ + γ₂ ψ₁ for every (a, φ); ψ̇₁ by central differences
    # of ψ₁ on RK4 steps of the plant's own dynamics, ḣ by differences of h.
    g1, g2 = 0.7, 1.9
    car = Ackermann(input="acceleration")
    model = AckermannHocbf(car=car, radius=0.1, a_max=3.0)
    cbf = CbfFilter(model, obstacles=obstacles, config=CbfConfig(alpha=g2, alpha1=g1))
    rng = np.random.default_rng(11)
    f = car.dynamics
    h = lambda x: distance(x[:2]) - model.margin  # noqa: E731
    dt = 1e-4

    def psi1(x, u):
        h_dot = (h(_rk4(f, x, u, dt)) - h(_rk4(f, x, u, -dt))) / (2 * dt)
        return h_dot + g1 * h(x)

    for _ in range(20):
        x = np.r_[rng.uniform(-0.5, 0.3, 2), rng.uniform(-np.pi, np.pi), rng.uniform(-1, 1)]
        u = np.r_[rng.uniform(-2, 2), rng.uniform(-0.5, 0.5)]
        rows = cbf.rows(x[None])
        kappa = np.tan(u[1]) / car.wheelbase
        lhs = rows.a[0, 0] @ [u[0], kappa] - rows.b[0, 0]
        step = 1e-3
        psi_dot = (psi1(_rk4(f, x, u, step), u) - psi1(_rk4(f, x, u, -step), u)) / (2 * step)
        assert lhs == pytest.approx(psi_dot + g2 * psi1(x, u), abs=2e-5)


def test_car_hocbf_maps_curvature_to_steering_and_brakes_along_the_speed():
    car = Ackermann(input="acceleration")
    model = AckermannHocbf(car=car, a_max=2.0)
    cbf = CbfFilter(model)
    out = cbf.filter([0.0, 0.0, 0.0, 0.5], [0.3, 1.2])  # no obstacle; φ beyond φ_max
    assert out.status == CbfStatus.ACTIVE
    np.testing.assert_allclose(out.safe_command, [0.3, car.steering_max], atol=1e-12)
    assert cbf.filter([0.0, 0.0, 0.0, 0.5], [-0.3, 0.2]).status == CbfStatus.PASS
    for v, a in [(0.4, -2.0), (-0.4, 2.0), (0.0, 0.0), (np.nan, 0.0)]:
        bad = cbf.filter([0.0, 0.0, 0.0, v], [np.nan, 0.0])
        assert bad.status == CbfStatus.INVALID_INPUT
        np.testing.assert_array_equal(bad.safe_command, [a, 0.0])
    # Head-on at 1 m/s, too close to stop at a_max: RELAXED, full braking, wheels straight.
    cbf = CbfFilter(
        model,
        obstacles=Obstacles(circles=[(0.6, 0.0, 0.2)]),
        config=CbfConfig(alpha=2.0, alpha1=1.0),
    )
    out = cbf.filter([0.0, 0.0, 0.0, 1.0], [1.0, 0.3])
    h = 0.6 - 0.2 - model.margin
    assert out.status == CbfStatus.RELAXED
    # ∇d = (−1, 0), ḣ = −v, κ = 0, J = [e, v² n]: −a ≥ (γ₁ + γ) v − γ γ₁ h.
    assert out.slack == pytest.approx((1.0 + 2.0) * 1.0 - 2.0 * h - 2.0, abs=1e-9)
    np.testing.assert_allclose(out.safe_command[0], -2.0, atol=1e-9)


def test_ackermann_steering_beyond_its_limit_is_clipped_not_passed():
    car = Ackermann()
    cbf = CbfFilter(AckermannCbf(car=car))
    out = cbf.filter([0.0, 0.0, 0.0], [0.3, 1.2])  # no obstacle; φ beyond φ_max = π/6
    assert out.status == CbfStatus.ACTIVE
    np.testing.assert_allclose(out.safe_command, [0.3, car.steering_max], atol=1e-12)
    reverse = cbf.filter([0.0, 0.0, 0.0], [-0.3, 0.2])
    assert reverse.status == CbfStatus.PASS
    np.testing.assert_array_equal(reverse.safe_command, [-0.3, 0.2])


# --- closed loops: forward invariance with an independent distance -----------------------


def _loop(
    model,
    plant_model,
    controller,
    *,
    command_port,
    period,
    t_final,
    obstacles=OBSTACLES,
    grid=None,
    moving=None,
    config=None,
    measured="state",
):
    builder = DiagramBuilder()
    plant = builder.AddSystem(Plant(plant_model))
    ctl = builder.AddSystem(controller)
    shield = builder.AddSystem(
        SafetyFilter(
            model,
            obstacles=obstacles,
            grid=grid,
            max_moving=0 if moving is None else len(moving.circles),
            config=config,
            period=period,
        )
    )
    builder.Connect(plant.GetOutputPort("state"), ctl.GetInputPort(measured))
    builder.Connect(plant.GetOutputPort("state"), shield.GetInputPort("state"))
    builder.Connect(ctl.GetOutputPort(command_port), shield.GetInputPort("command"))
    builder.Connect(shield.GetOutputPort("safe_command"), plant.get_input_port())
    if moving is not None:
        source = builder.AddSystem(moving)
        builder.Connect(source.get_output_port(), shield.GetInputPort("obstacles"))
    logs = {
        "state": LogVectorOutput(plant.GetOutputPort("state"), builder, 1 / 64),
        "status": LogVectorOutput(shield.GetOutputPort("status"), builder, 1 / 64),
        "min_barrier": LogVectorOutput(shield.GetOutputPort("min_barrier"), builder, 1 / 64),
    }
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    Simulator(diagram, context).AdvanceTo(t_final)
    out = {name: log.FindLog(context).data().T for name, log in logs.items()}
    out["t"] = logs["state"].FindLog(context).sample_times()
    return out


# Continuous filter: the barrier holds up to the integrator's accuracy; sampled at 1/64 s
# it may dip by at most (1/64 s)·(max point speed) between samples (cf. SafetyFilter).
@pytest.mark.parametrize("period", [None, 1 / 64])
def test_unicycle_stays_clear_of_circles_and_a_polygon_and_gets_past_them(period):
    model = UnicycleCbf(radius=0.1, lookahead=0.15, v_max=0.5, omega_max=2.0)
    config = CbfConfig(alpha=2.0, weights=(1.0, 0.05))
    t_final = 15.0
    log = _loop(
        model,
        Unicycle(),
        WaypointFollower([(4.0, 0.0)], v_max=0.4),
        command_port="command",
        measured="pose",
        period=period,
        t_final=t_final,
        config=config,
    )
    X = log["state"]
    look = X[:, :2] + model.lookahead * np.c_[np.cos(X[:, 2]), np.sin(X[:, 2])]
    barrier = _clearance(look) - model.margin  # h recomputed by shapely
    tol = 1e-4 if period is None else 0.5 * period
    assert barrier.min() >= -tol - SHAPE_TOL
    assert barrier.min() < 0.02  # the filter did bind: the test is not vacuous
    assert _clearance(X[:, :2]).min() >= model.radius - tol  # the disc is clear
    if period is None:  # min_barrier is the same barrier at the same instants
        np.testing.assert_allclose(log["min_barrier"][:, 0], barrier, atol=2 * SHAPE_TOL)
    assert X[-1, 0] > 3.3  # progress: past the obstacles it met
    assert np.any(log["status"] == CbfStatus.ACTIVE)


class _CarToGoal(LeafSystem):
    """A nominal car controller that ignores obstacles: constant speed, steering at the
    goal (pure pursuit on the goal point, look-ahead 0.5 m)."""

    def __init__(self, goal, speed, wheelbase, speed_gain=None):
        super().__init__()
        self.goal, self.speed, self.wheelbase = np.asarray(goal, float), speed, wheelbase
        self.speed_gain = speed_gain  # a = k (speed − v) for a car with a speed state
        self._pose = self.DeclareVectorInputPort("pose", 3 if speed_gain is None else 4)
        self.DeclareVectorOutputPort("command", 2, self._calc)

    def _calc(self, context, output):
        state = self._pose.Eval(context)
        x, y, theta = state[:3]
        alpha = np.angle(np.exp(1j * (np.arctan2(self.goal[1] - y, self.goal[0] - x) - theta)))
        drive = self.speed if self.speed_gain is None else self.speed_gain * (self.speed - state[3])
        output.SetFromVector([drive, np.arctan(4 * self.wheelbase * np.sin(alpha))])


def test_ackermann_car_stays_clear_and_gets_past():
    car = Ackermann()
    model = AckermannCbf(car=car, radius=0.1, lookahead=0.15)
    log = _loop(
        model,
        car,
        _CarToGoal([4.5, 0.0], 0.4, car.wheelbase),
        command_port="command",
        measured="pose",
        period=1 / 64,
        t_final=12.0,
        config=CbfConfig(alpha=1.0, weights=(1.0, 0.005)),
    )
    X = log["state"]
    look = X[:, :2] + model.lookahead * np.c_[np.cos(X[:, 2]), np.sin(X[:, 2])]
    barrier = _clearance(look) - model.margin
    assert barrier.min() >= -1 / 128
    assert barrier.min() < 0.05
    assert _clearance(X[:, :2]).min() >= model.radius
    assert X[-1, 0] > 3.5


@pytest.mark.parametrize("period", [None, 1 / 64])
def test_car_with_a_speed_state_hocbf_stays_clear_and_gets_past(period):
    car = Ackermann(input="acceleration")
    model = AckermannHocbf(car=car, radius=0.1, a_max=1.5)
    log = _loop(
        model,
        car,
        _CarToGoal([4.5, 0.0], 0.5, car.wheelbase, speed_gain=2.0),
        command_port="command",
        measured="pose",
        period=period,
        t_final=14.0,
        config=CbfConfig(alpha=3.0, alpha1=1.5, weights=(1.0, 0.002)),
    )
    X = log["state"]
    barrier = _clearance(X[:, :2]) - model.margin
    tol = 1e-4 if period is None else 0.5 * period
    assert barrier.min() >= -tol - SHAPE_TOL
    assert barrier.min() < 0.05  # it had to steer or brake
    assert X[-1, 0] > 3.3
    assert np.any(log["status"] == CbfStatus.ACTIVE)
    assert not np.any(log["status"] == CbfStatus.RELAXED)


def test_car_hocbf_keeps_every_seeded_start_clear():
    # 200 seeded cars among random circles, each starting safe with ψ₁ ≥ 0 and a nominal
    # command that ignores the obstacles (full throttle, random steering), simulated by
    # RK4 at 1 ms with the filter sampled every step: h ≥ 0 (the circles' closed-form
    # distance) along every run, where the same cars unfiltered hit.
    rng = np.random.default_rng(5)
    car = Ackermann(input="acceleration")
    model = AckermannHocbf(car=car, radius=0.1, a_max=2.0)
    circles = np.c_[rng.uniform(-2, 2, (12, 2)), rng.uniform(0.1, 0.4, 12)]
    g1 = 0.6
    config = CbfConfig(alpha=3.0, alpha1=g1, weights=(1.0, 0.002))
    cbf = CbfFilter(model, obstacles=Obstacles(circles=circles), config=config)

    def barrier(x):
        offset = x[:, None, :2] - circles[None, :, :2]
        return (np.hypot(offset[..., 0], offset[..., 1]) - circles[:, 2]).min(1) - model.margin

    B = 400
    x = np.c_[rng.uniform(-2.5, 2.5, (B, 2)), rng.uniform(-np.pi, np.pi, B), rng.uniform(0, 1, B)]
    offset = x[:, None, :2] - circles[None, :, :2]
    unit = offset / np.linalg.norm(offset, axis=2, keepdims=True)
    h_dot = np.einsum("bki,bi->bk", unit, x[:, 3:4] * np.c_[np.cos(x[:, 2]), np.sin(x[:, 2])])
    keep = (barrier(x) > 0.05) & np.all(h_dot + g1 * cbf.rows(x).h >= 0.0, axis=1)  # ψ₁ ≥ 0
    x = x[keep][:200]
    assert len(x) == 200
    free = x.copy()
    nominal = np.c_[np.full(len(x), 2.0), rng.uniform(-0.5, 0.5, len(x))]
    lowest, lowest_free = barrier(x), barrier(free)
    statuses = np.zeros(4, int)
    for _ in range(2000):
        out = cbf.filter_batch(x, nominal)
        statuses += np.bincount(out.status, minlength=4)
        x = _rk4(car.dynamics, x, out.safe_command, 1e-3)
        free = _rk4(car.dynamics, free, nominal, 1e-3)
        lowest, lowest_free = np.minimum(lowest, barrier(x)), np.minimum(lowest_free, barrier(free))
    assert lowest.min() >= -1e-5
    assert np.sum(lowest_free < -model.radius) >= 20  # unfiltered, the car's centre hits
    assert statuses[CbfStatus.ACTIVE] > 0 and statuses[CbfStatus.RELAXED] == 0


@pytest.mark.parametrize("period", [None, 1 / 64])
def test_planar_double_integrator_hocbf_stays_clear_and_reaches_the_goal(period):
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0
    model = DoubleIntegratorCbf(radius=0.1, a_max=1.0)
    log = _loop(
        model,
        LinearPlant(A, B),
        StateFeedback([[1.0, 0, 1.5, 0], [0, 1.0, 0, 1.5]], x_ref=[4.0, 0, 0, 0]),
        command_port="control",
        period=period,
        t_final=10.0,
        config=CbfConfig(alpha=2.0, alpha1=1.0),
    )
    X = log["state"]
    clearance = _clearance(X[:, :2]) - model.margin
    assert clearance.min() >= -1e-4 - SHAPE_TOL
    assert clearance.min() < 0.3
    assert np.linalg.norm(X[-1, :2] - [4.0, 0.0]) < 0.05
    assert not np.any(log["status"] == CbfStatus.RELAXED)


def test_unicycle_yields_to_a_moving_obstacle_crossing_its_way():
    # A disc of radius 0.3 m crosses y = 0 at x = 2 m, upwards at 0.5 m/s.
    source = MovingObstacleSource([(2.0, -2.0, 0.3)], [(0.0, 0.5)])
    model = UnicycleCbf(radius=0.1, lookahead=0.15)
    log = _loop(
        model,
        Unicycle(),
        WaypointFollower([(4.0, 0.0)], v_max=0.4),
        command_port="command",
        measured="pose",
        period=None,
        t_final=12.0,
        obstacles=None,
        moving=source,
        config=CbfConfig(alpha=2.0, weights=(1.0, 0.05)),
    )
    X, t = log["state"], log["t"]
    look = X[:, :2] + model.lookahead * np.c_[np.cos(X[:, 2]), np.sin(X[:, 2])]
    rows = np.array([source.at(ti)[0] for ti in t])
    distance = shapely.distance(shapely.points(look), shapely.points(rows[:, :2])) - rows[:, 2]
    barrier = distance - model.margin
    assert barrier.min() >= -1e-4
    assert barrier.min() < 0.05  # it had to yield
    centre = shapely.distance(shapely.points(X[:, :2]), shapely.points(rows[:, :2])) - rows[:, 2]
    assert centre.min() >= model.radius - 1e-4
    assert X[-1, 0] > 3.5


def test_grid_barrier_keeps_the_robot_off_the_occupied_cells():
    res = 0.05
    occupied = np.zeros((40, 80), bool)  # x ∈ [0, 4), y ∈ [−1, 1)
    occupied[21:31, 30:36] = True  # x ∈ [1.5, 1.8), y ∈ [0.05, 0.55)
    grid = GridDistance(occupied, res, origin=(0.0, -1.0))
    model = UnicycleCbf(radius=0.1, lookahead=0.15)
    log = _loop(
        model,
        Unicycle(),
        WaypointFollower([(3.5, 0.0)], v_max=0.4),
        command_port="command",
        measured="pose",
        period=1 / 64,
        t_final=14.0,
        obstacles=None,
        grid=grid,
        config=CbfConfig(alpha=2.0, weights=(1.0, 0.05)),
    )
    X = log["state"]
    rows, cols = np.nonzero(occupied)
    lo = np.c_[cols * res, -1.0 + rows * res]  # each occupied cell's square
    gap = np.maximum(np.maximum(lo[None] - X[:, None, :2], X[:, None, :2] - (lo[None] + res)), 0)
    distance = np.linalg.norm(gap, axis=2).min(axis=1)  # centre to the nearest cell
    assert distance.min() >= model.radius
    assert distance.min() < model.radius + 2 * model.lookahead + res  # it came close
    assert np.nanmin(log["min_barrier"]) < 0.01
    assert X[-1, 0] > 2.5


# --- bad input and errors ----------------------------------------------------------------


@pytest.mark.parametrize(
    "state, command",
    [([np.nan, 0.0, 0.0], [0.3, 0.1]), ([0.0, 0.0, 0.0], [0.3, np.inf])],
)
def test_non_finite_state_or_command_brakes(state, command):
    block = SafetyFilter(UnicycleCbf(), obstacles=OBSTACLES)
    context = block.CreateDefaultContext()
    block.GetInputPort("state").FixValue(context, state)
    block.GetInputPort("command").FixValue(context, command)
    np.testing.assert_array_equal(block.GetOutputPort("safe_command").Eval(context), [0, 0])
    assert block.GetOutputPort("status").Eval(context)[0] == CbfStatus.INVALID_INPUT
    assert np.isnan(block.GetOutputPort("min_barrier").Eval(context)[0])
    assert not block.GetOutputPort("active").Eval(context).any()


def test_non_finite_or_unconnected_obstacles_brake_the_double_integrator():
    block = SafetyFilter(DoubleIntegratorCbf(a_max=2.0), max_moving=1)
    context = block.CreateDefaultContext()
    block.GetInputPort("state").FixValue(context, [0.0, 0.0, 0.3, -0.4])
    block.GetInputPort("command").FixValue(context, [0.5, 0.5])
    braking = [-2.0 * 0.3 / 0.4, 2.0]  # full deceleration along the velocity
    np.testing.assert_allclose(block.GetOutputPort("safe_command").Eval(context), braking)
    assert block.GetOutputPort("status").Eval(context)[0] == CbfStatus.INVALID_INPUT
    block.GetInputPort("obstacles").FixValue(context, [1.0, 1.0, 0.2, np.nan, 0.0])
    np.testing.assert_allclose(block.GetOutputPort("safe_command").Eval(context), braking)
    assert block.GetOutputPort("status").Eval(context)[0] == CbfStatus.INVALID_INPUT
    block.GetInputPort("obstacles").FixValue(context, [0.0] * 5)  # an empty slot
    assert block.GetOutputPort("status").Eval(context)[0] == CbfStatus.PASS
    assert block.GetOutputPort("min_barrier").Eval(context)[0] == np.inf


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda: CbfConfig(alpha=-1.0), ValueError, "alpha must be"),
        (lambda: CbfConfig(alpha="fast"), TypeError, "alpha must be a positive gain"),
        (lambda: CbfConfig(alpha=lambda h: h + 0.1), ValueError, "class-K"),
        (lambda: CbfConfig(alpha=lambda h: -h), ValueError, "class-K"),
        (lambda: CbfConfig(alpha=lambda h: 1.0), ValueError, "same shape"),
        (lambda: CbfConfig(alpha1=np.tanh), TypeError, "alpha1_derivative"),
        (lambda: CbfConfig(weights=[[1, 2], [2, 1]]), ValueError, "positive definite"),
        (lambda: CbfConfig(weights=[1, 0]), ValueError, "weights must be finite and > 0"),
        (lambda: CbfConfig(weights=np.eye(3)), ValueError, r"expected \(2, 2\)"),
        (lambda: CbfConfig(margin=-0.1), ValueError, "margin must be"),
        (lambda: UnicycleCbf(v_min=0.1), ValueError, "v_min must be finite and <= 0"),
        (lambda: UnicycleCbf(radius=-1), ValueError, "radius must be"),
        (lambda: AckermannCbf(car=Unicycle()), TypeError, "car must be an Ackermann"),
        (
            lambda: AckermannCbf(car=Ackermann(input="acceleration")),
            TypeError,
            r'car must be an Ackermann\(input="speed"\)',
        ),
        (lambda: AckermannHocbf(car=Ackermann()), TypeError, "input=.acceleration"),
        (lambda: AckermannHocbf(a_max=-1.0), ValueError, "a_max must be"),
        (lambda: DoubleIntegratorCbf(a_max=0), ValueError, "a_max must be"),
        (lambda: SafetyFilter(Unicycle()), TypeError, "model must be a CbfModel"),
        (lambda: SafetyFilter(UnicycleCbf(), max_moving=-1), ValueError, "max_moving must be"),
        (lambda: SafetyFilter(UnicycleCbf(), obstacles=[(1, 0, 1)]), TypeError, "Obstacles"),
        (lambda: SafetyFilter(UnicycleCbf(), period=0.0), ValueError, "period must be"),
        (lambda: SafetyFilter(UnicycleCbf(), config={"alpha": 1}), TypeError, "CbfConfig"),
    ],
)
def test_bad_configuration_is_rejected(make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_callable_class_k_is_used_as_given():
    # α(h) = h³ + h: the row's right-hand side is −α(h).
    cbf = CbfFilter(
        UnicycleCbf(),
        obstacles=Obstacles(circles=[(1.0, 0.0, 0.3)]),
        config=CbfConfig(alpha=lambda h: h**3 + h),
    )
    rows = cbf.rows(np.array([[0.0, 0.0, 0.0]]))
    h = rows.h[0, 0]
    assert rows.b[0, 0] == pytest.approx(-(h**3 + h), abs=1e-15)
