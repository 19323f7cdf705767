"""Hard cases of the analysis layer (issue 13, section 2), each against a closed form or an
independent oracle (python-control, scipy, a Padé delay, a hand-derived transfer function).

Tolerances: crossover frequencies and margins are exact up to rounding (1e-8 relative);
python-control's own polynomial root finding agrees to ~1e-6 on the hard cases.
"""

import control as ct
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from scipy.optimize import brentq
from scipy.stats import ortho_group

from modelfirst.analysis.design import dlqr, finite_horizon_lqr, lqr, place
from modelfirst.analysis.linear import (
    controllability_matrix,
    controllability_rank,
    controllability_staircase,
    is_stabilizable,
    is_stable,
    observability_rank,
    poles,
    uncontrollable_modes,
    unobservable_modes,
)
from modelfirst.analysis.loops import LinearLoop, LoopSpec, analyze
from modelfirst.analysis.margins import loop_margins
from modelfirst.analysis.response import step_metrics
from modelfirst.systems.controllers import DiscretePid, Pid, PidConfig
from modelfirst.systems.estimators import TimeVaryingKalmanFilter
from modelfirst.systems.plants import DcMotor, DiscreteMotor, Plant

JORDAN3 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
B_VELOCITY = np.array([[0.0], [1.0], [0.0]])  # position, velocity, constant bias: bias unforced


def rotated(A, B, seed):
    Q = ortho_group.rvs(A.shape[0], random_state=seed)
    return Q.T @ A @ Q, Q.T @ B


# --- PBH / staircase: exactly n − rank modes ----------------------------------------------


def test_a_repeated_eigenvalue_is_listed_once_per_uncontrollable_mode():
    A, B = np.diag([-1.0, -1.0, -2.0]), np.array([[1.0], [0.0], [1.0]])
    assert np.linalg.matrix_rank(controllability_matrix(A, B)) == 2
    assert uncontrollable_modes(A, B) == [pytest.approx(-1.0)]
    assert controllability_rank(A, B) == 2


def test_two_identical_carts_under_one_force_have_two_uncontrollable_modes():
    cart = np.array([[0.0, 1.0], [0.0, 0.0]])
    A, B = scipy.linalg.block_diag(cart, cart), np.array([[0.0], [1.0], [0.0], [1.0]])
    modes = uncontrollable_modes(A, B)
    assert len(modes) == 4 - np.linalg.matrix_rank(controllability_matrix(A, B)) == 2
    # The difference cart is a Jordan block at 0: its eigenvalues are found to ~√ε.
    np.testing.assert_allclose(modes, [0.0, 0.0], atol=1e-7)
    assert not is_stabilizable(A, B)


@pytest.mark.parametrize("seed", range(5))
def test_a_rotated_jordan_block_is_not_called_controllable(seed):
    # Position / velocity / constant bias: the bias is not driven; after an orthogonal
    # change of coordinates the triple eigenvalue 0 moves by ε^(1/3), far beyond a
    # per-eigenvalue PBH rank tolerance.
    A, B = rotated(JORDAN3, B_VELOCITY, seed)
    assert controllability_rank(A, B) == 2
    modes = uncontrollable_modes(A, B)
    assert len(modes) == 1 and abs(modes[0]) < 1e-12
    assert not is_stabilizable(A, B)
    # Observability, by duality: only the position is measured, the bias is seen.
    C = np.array([[1.0, 0.0, 0.0]]) @ ortho_group.rvs(3, random_state=seed)
    assert observability_rank(A, C) == 3 and unobservable_modes(A, C) == []
    with pytest.raises(ValueError, match="not controllable"):
        place(A, B, [-1.0, -2.0, -3.0])


def test_staircase_counts_match_ctrb_rank_on_random_decompositions(rng):
    # A = T [[A11, A12], [0, A22]] Tᵀ with (A11, B1) controllable and A22 repeated or
    # defective: exactly dim A22 modes, the eigenvalues of A22.
    blocks = [
        np.array([[-1.0, 1.0], [0.0, -1.0]]),  # Jordan at −1
        np.diag([0.5, 0.5]),  # repeated, semisimple
        np.array([[0.0]]),
        np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]),  # Jordan at 0
    ]
    for k, A22 in enumerate(blocks):
        for m in (1, 2):
            nc, nu = 3, A22.shape[0]
            A11, B1 = rng.normal(size=(nc, nc)), rng.normal(size=(nc, m))
            A = np.block([[A11, rng.normal(size=(nc, nu))], [np.zeros((nu, nc)), A22]])
            B = np.vstack([B1, np.zeros((nu, m))])
            T = ortho_group.rvs(nc + nu, random_state=100 + k)
            A, B = T @ A @ T.T, T @ B
            stair = controllability_staircase(A, B)
            assert stair.rank == nc
            np.testing.assert_allclose(stair.T.T @ stair.T, np.eye(nc + nu), atol=1e-12)
            np.testing.assert_allclose(stair.A[nc:, :nc], 0.0, atol=1e-12)
            modes = uncontrollable_modes(A, B)
            assert len(modes) == nu
            expected = np.linalg.eigvals(A22)
            tol = 1e-4 if nu == 3 else 1e-6  # ε^(1/3) for the triple Jordan block
            np.testing.assert_allclose(np.sort_complex(modes), np.sort_complex(expected), atol=tol)
            # Observability of the transposed (dual) system.
            assert observability_rank(A.T, B.T) == nc
            assert len(unobservable_modes(A.T, B.T)) == nu


def test_staircase_rank_equals_ctrb_rank_on_well_conditioned_systems(rng):
    for _ in range(20):
        n, m = int(rng.integers(2, 6)), int(rng.integers(1, 3))
        A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
        assert controllability_rank(A, B) == np.linalg.matrix_rank(ct.ctrb(A, B)) == n
        assert uncontrollable_modes(A, B) == []


# --- LQR: semidefinite weights, and never a SystemExit --------------------------------------


def test_dlqr_with_a_rank_one_output_weight_matches_scipy(rng):
    # Q = cᵀc: Drake's DARE aborted (SystemExit) on most of these.
    for _ in range(50):
        A = rng.normal(size=(3, 3))
        A *= 0.95 / np.abs(np.linalg.eigvals(A)).max()
        B, c = rng.normal(size=(3, 1)), rng.normal(size=(1, 3))
        K, S = dlqr(A, B, c.T @ c, [[1.0]])
        S_ref = scipy.linalg.solve_discrete_are(A, B, c.T @ c, np.eye(1))
        np.testing.assert_allclose(S, S_ref, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(K, np.linalg.solve(1 + B.T @ S_ref @ B, B.T @ S_ref @ A))
        assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1.0


@pytest.mark.parametrize(
    ("call", "match"),
    [
        # The uncontrollable mode 1.5 is unstable: no feedback stabilises it.
        (lambda: dlqr(np.diag([1.5, 0.5]), [[0.0], [1.0]], np.eye(2), [[1.0]]), "stabilisable"),
        (lambda: lqr(np.diag([1.0, -1.0]), [[0.0], [1.0]], np.eye(2), [[1.0]]), "stabilisable"),
        # An undamped oscillator that Q does not see: no stabilising Riccati solution.
        (
            lambda: lqr([[0.0, 1.0], [-1.0, 0.0]], [[0.0], [1.0]], np.zeros((2, 2)), [[1.0]]),
            "imaginary axis",
        ),
        (lambda: dlqr(np.eye(1), [[1.0]], [[0.0]], [[1.0]]), "unit circle"),
        (
            lambda: finite_horizon_lqr(np.zeros((1, 1)), [[1.0]], [[1.0]], [[1.0]], -1.0),
            "t_final must be finite and > 0",
        ),
        (
            lambda: finite_horizon_lqr(np.zeros((1, 1)), [[1.0]], [[1.0]], [[1.0]], 1.0, [[-1.0]]),
            "Qf must be positive semidefinite",
        ),
    ],
)
def test_riccati_failures_are_value_errors_before_drake_runs(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_lqr_of_an_unstable_mode_that_q_does_not_see_mirrors_it():
    # Q = 0 with A = diag(1, −1): the stabilising solution mirrors λ = 1 to −1 (K = [2, 0]).
    K, _ = lqr(np.diag([1.0, -1.0]), [[1.0], [1.0]], np.zeros((2, 2)), [[1.0]])
    np.testing.assert_allclose(K, [[2.0, 0.0]], atol=1e-10)


# --- margins: no missed crossover ----------------------------------------------------------


def ss(num, den):
    return scipy.signal.tf2ss(num, den)


@pytest.mark.parametrize("k", [2000.0, 1e-4])
def test_far_integrator_crossovers(k):
    m = loop_margins(*ss([k], [1.0, 0.0]))
    assert m.gain_crossover_rad_s == pytest.approx(k, rel=1e-12)
    assert m.phase_deg == pytest.approx(90.0, abs=1e-9)
    assert m.delay_s == pytest.approx(np.pi / (2 * k), rel=1e-12)
    assert m.gain_db == np.inf
    assert loop_margins(num=[k], den=[1.0, 0.0]).gain_crossovers == m.gain_crossovers


def test_lightly_damped_resonance_has_both_crossovers():
    # L = g/(s² + 2ζs + 1), ζ = 1e-4, peak 1.5: |L| = 1 at u = ω² with
    # (1 − u)² + 4ζ²u = g² (closed form), phase margins 180° − atan2(2ζω, 1 − u).
    zeta = 1e-4
    g = 1.5 * 2 * zeta
    m = loop_margins(*ss([g], [1.0, 2 * zeta, 1.0]))
    c = 2 * zeta
    disc = np.sqrt(4 * (g**2 - c**2) + c**4)
    one_minus_u = np.array([c**2 / 2 + disc / 2, c**2 / 2 - disc / 2])
    w = np.sqrt(1 - one_minus_u)
    pm = 180 - np.degrees(np.arctan2(c * w, one_minus_u))
    assert m.phase_deg == pytest.approx(pm[1], rel=1e-8)
    assert m.gain_crossover_rad_s == pytest.approx(w[1], rel=1e-12)
    got = m.gain_crossovers
    np.testing.assert_allclose([x.frequency_rad_s for x in got], w, rtol=1e-12)
    np.testing.assert_allclose([x.phase_margin_deg for x in got], pm, rtol=1e-8)
    _, pm_ct, *_ = ct.stability_margins(ct.tf([g], [1, 2 * zeta, 1]), returnall=True)
    np.testing.assert_allclose(sorted(pm_ct), sorted(pm), atol=1e-5)


DM_LOOP = ct.tf([2.0], [1.0, 3.0, 3.0, 1.0]) * ct.tf([9.0], [1.0, 0.06, 9.0])


def test_delay_margin_when_one_crossover_has_a_negative_phase_margin():
    # Three crossovers (PM 61.7°, −49.1°, 164.4°), a stable closed loop: the delay
    # margin is min (PM_i mod 360°)/ω_i = 0.931 s (not 0), confirmed by a Padé-10 delay.
    num, den = DM_LOOP.num[0][0], DM_LOOP.den[0][0]
    m = loop_margins(*ss(num, den))
    _, pm_ct, _, _, wc_ct, _ = ct.stability_margins(DM_LOOP, returnall=True)
    expected = min(np.deg2rad(np.remainder(p, 360)) / w for p, w in zip(pm_ct, wc_ct, strict=True))
    assert m.delay_s == pytest.approx(expected, rel=1e-8)
    assert m.delay_s == pytest.approx(0.931, abs=5e-4)
    assert m.closed_loop_stable
    np.testing.assert_allclose([g.frequency_rad_s for g in m.gain_crossovers], wc_ct, rtol=1e-8)
    np.testing.assert_allclose([g.phase_margin_deg for g in m.gain_crossovers], pm_ct, atol=1e-6)
    np.testing.assert_allclose(
        [g.delay_margin_s for g in m.gain_crossovers],
        np.deg2rad(np.remainder(pm_ct, 360)) / wc_ct,
        rtol=1e-8,
    )
    for tau, stable in ((0.925, True), (0.937, False)):
        pade = ct.tf(*ct.pade(tau, 10))
        assert np.all(ct.feedback(DM_LOOP * pade, 1).poles().real < 0) == stable
        assert loop_margins(num=num, den=den, delay_s=tau).closed_loop_stable == stable


def test_a_dead_time_shifts_the_phase_and_creates_phase_crossovers():
    # L = k e^{−sτ}/s: crossover ω = k, PM = 90° − kτ; phase crossovers where
    # ωτ = π/2 + 2πn, gain margin 20 log10(ω/k) there; delay margin π/(2k) − τ.
    k, tau = 4.0, 0.1
    m = loop_margins([[0.0]], [[1.0]], [[k]], delay_s=tau)
    assert m.phase_deg == pytest.approx(90.0 - np.degrees(k * tau), rel=1e-12)
    assert m.delay_s == pytest.approx(np.pi / (2 * k) - tau, rel=1e-12)
    w = (np.pi / 2 + 2 * np.pi * np.arange(5)) / tau
    got = [p.frequency_rad_s for p in m.phase_crossovers[:5]]
    np.testing.assert_allclose(got, w, rtol=1e-10)
    np.testing.assert_allclose(
        [p.gain_margin_db for p in m.phase_crossovers[:5]], 20 * np.log10(w / k), rtol=1e-10
    )
    assert m.gain_db == pytest.approx(20 * np.log10(w[0] / k), rel=1e-10)
    assert m.closed_loop_stable and m.dead_time_s == tau
    late = loop_margins([[0.0]], [[1.0]], [[k]], delay_s=0.5)
    assert not late.closed_loop_stable and late.delay_s == 0.0 and late.gain_db < 0


def test_dead_time_phase_crossovers_match_a_dense_grid(rng):
    # Independent oracle: sign changes of ∠(−L(jω)e^{−jωτ}) on a 200 000-point grid,
    # refined by Brent's method; every one is found, in order, up to 30/τ.
    np.random.seed(12)  # noqa: NPY002
    for _ in range(5):
        sys = ct.rss(3, 1, 1, strictly_proper=True)
        A, B, C = sys.A, sys.B, 3 * sys.C
        tau = float(rng.uniform(0.05, 0.5))
        m = loop_margins(A, B, C, delay_s=tau)

        def offset(w, A=A, B=B, C=C, tau=tau):
            L = (C @ np.linalg.solve(1j * w * np.eye(3) - A, B))[0, 0]
            return np.angle(-L * np.exp(-1j * w * tau))

        w = np.linspace(1e-6, 30 / tau, 200_000)
        M = 1j * w[:, None, None] * np.eye(3) - A
        L = (C @ np.linalg.solve(M, np.broadcast_to(B, (w.size, 3, 1))))[:, 0, 0]
        off = np.angle(-L * np.exp(-1j * w * tau))
        hits = np.flatnonzero((np.sign(off[:-1]) != np.sign(off[1:])) & (np.abs(off[:-1]) < 1))
        expected = [brentq(offset, w[i], w[i + 1], xtol=1e-13) for i in hits]
        got = [p.frequency_rad_s for p in m.phase_crossovers if 0 < p.frequency_rad_s < w[-1]]
        np.testing.assert_allclose(got, expected, rtol=1e-9)


def test_discrete_dead_time_is_exact_and_counted_in_samples():
    # L(z)·z^{-d}: the same as the augmented model, with python-control as the oracle.
    T = 0.1
    L = ct.tf([0.3, 0.1], [1.0, -1.2, 0.5], T)
    d = 3
    m = loop_margins(num=L.num[0][0], den=L.den[0][0], period=T, delay_s=d * T)
    delayed = L * ct.tf([1.0], [1.0, 0.0, 0.0, 0.0], T)
    _, pm_ct, _, _, wc_ct, _ = ct.stability_margins(delayed, returnall=True)
    np.testing.assert_allclose([g.frequency_rad_s for g in m.gain_crossovers], wc_ct, rtol=1e-8)
    np.testing.assert_allclose([g.phase_margin_deg for g in m.gain_crossovers], pm_ct, atol=1e-6)
    assert m.closed_loop_stable == bool(np.all(np.abs(ct.feedback(delayed, 1).poles()) < 1))
    assert m.delay_samples == pytest.approx(m.delay_s / T)
    with pytest.raises(ValueError, match="whole number of periods"):
        loop_margins(num=L.num[0][0], den=L.den[0][0], period=T, delay_s=0.25)


def test_discrete_crossover_near_nyquist():
    # L = k/(z + 0.9), T = 0.1: |e^{jθ} + 0.9| = k at cos θ = (k² − 1.81)/1.8, close to π;
    # at Nyquist L(−1) = −10k: gain margin −20 log10(10k).
    T, k = 0.1, 0.105
    m = loop_margins(*ss([k], [1.0, 0.9]), period=T)
    theta = np.arccos((k**2 - 1.81) / 1.8)
    assert m.gain_crossover_rad_s == pytest.approx(theta / T, rel=1e-10)
    assert m.phase_crossover_rad_s == pytest.approx(np.pi / T)
    assert m.gain_db == pytest.approx(-20 * np.log10(10 * k), rel=1e-10)
    assert not m.closed_loop_stable  # z = −0.9 − k: outside the unit circle
    _, pm_ct, *_ = ct.stability_margins(ct.tf([k], [1.0, 0.9], T))
    assert m.phase_deg == pytest.approx(pm_ct, abs=1e-6)


def test_discrete_delay_margin_counts_the_nyquist_end():
    # L = −0.8/(z + 0.5): closed loop z − 0.3 (stable); its one crossover alone would
    # allow (PM mod 360°)/ω ≈ 2.05 samples, yet one sample destabilises
    # (z² + 0.5z − 0.8 has a root at −1.18): L(−1) = 1.6 > 1 changes sign with each
    # sample. The delay margin is T arccos(−1/1.6)/π ≈ 0.715 T.
    T = 0.1
    m = loop_margins(*ss([-0.8], [1.0, 0.5]), period=T)
    assert m.closed_loop_stable
    (crossover,) = m.gain_crossovers
    assert crossover.delay_margin_s / T == pytest.approx(2.05, abs=0.01)
    assert m.nyquist_delay_s == pytest.approx(T * np.arccos(-1 / 1.6) / np.pi, rel=1e-12)
    assert m.delay_s == m.nyquist_delay_s and m.delay_samples < 1
    L = ct.tf([-0.8], [1.0, 0.5], T)
    assert np.all(np.abs(ct.feedback(L, 1).poles()) < 1)
    assert np.any(np.abs(ct.feedback(L * ct.tf([1.0], [1.0, 0.0], T), 1).poles()) > 1)
    assert not loop_margins(*ss([-0.8], [1.0, 0.5]), period=T, delay_s=T).closed_loop_stable


def test_discrete_delay_margin_is_the_whole_number_of_samples_that_destabilises():
    # Oracle: closed-loop poles with d extra samples (python-control), d = 0, 1, ...
    np.random.seed(21)  # noqa: NPY002
    checked = 0
    for _ in range(120):
        sys = ct.drss(int(np.random.randint(1, 5)), 1, 1)  # noqa: NPY002
        sys = ct.ss(sys.A, sys.B, 2.5 * sys.C, 0.0, 1.0)
        m = loop_margins(sys.A, sys.B, sys.C, sys.D, period=1.0)
        if not m.closed_loop_stable or m.delay_samples > 20:
            continue
        checked += 1
        first_unstable = int(np.floor(m.delay_samples)) + 1
        for d in range(first_unstable + 1):
            delayed = sys * ct.tf([1.0], [1.0] + [0.0] * d, 1.0)
            stable = bool(np.all(np.abs(ct.feedback(delayed, 1).poles()) < 1))
            assert stable == (d < m.delay_samples)
    assert checked >= 10


def test_biproper_non_minimum_phase_loop_gain_margin_at_infinity():
    # L = 0.5(1 − s)/(s + 1): L(j∞) = −0.5; 1 + kL = 0 ⇔ s(1 − k/2) + 1 + k/2 = 0,
    # stable for k < 2: gain margin +6.02 dB, at ω = ∞ (python-control misses it).
    m = loop_margins(*ss([-0.5, 0.5], [1.0, 1.0]))
    assert m.gain_db == pytest.approx(20 * np.log10(2), rel=1e-12)
    assert m.phase_crossover_rad_s == np.inf
    assert m.closed_loop_stable and m.phase_deg == np.inf


def test_biproper_loops_with_feedthrough_match_python_control():
    np.random.seed(11)  # noqa: NPY002  (python-control's rss uses numpy's global RNG)
    for _ in range(15):
        sys = ct.rss(3, 1, 1)
        sys = ct.ss(sys.A, sys.B, 4 * sys.C, 0.6 * np.random.randn())  # noqa: NPY002
        m = loop_margins(sys.A, sys.B, sys.C, sys.D)
        _, pm, _, _, wc, _ = ct.stability_margins(sys, returnall=True)
        np.testing.assert_allclose([g.frequency_rad_s for g in m.gain_crossovers], wc, rtol=1e-7)
        np.testing.assert_allclose([g.phase_margin_deg for g in m.gain_crossovers], pm, atol=1e-5)
        assert m.closed_loop_stable == bool(np.all(ct.feedback(sys, 1).poles().real < 0))
        if abs(sys.D[0, 0]) >= 1:
            assert m.delay_s == 0.0  # any dead time destabilises: |L(j∞)| ≥ 1


def test_transfer_function_input_with_a_cancelled_integrator_and_an_improper_loop():
    # s/(s(s + 1)): the hidden integrator makes the closed loop only marginally stable,
    # and no spurious crossover appears at ω = 0.
    m = loop_margins(num=[1.0, 0.0], den=[1.0, 1.0, 0.0])
    assert m.gain_crossovers == () and m.phase_crossovers == ()
    assert not m.closed_loop_stable
    # Improper L = (0.5s² + 0.2s + 0.4)/s, analysed through 1/L: |L(jω)| = 1 where
    # 0.4 − 0.5ω² = ±√0.96 ω; ∠L = −∠(1/L) (python-control on 1/L as the oracle).
    num, den = np.array([0.5, 0.2, 0.4]), np.array([1.0, 0.0])
    mi = loop_margins(num=num, den=den)
    r = np.sqrt(0.96)
    w = np.array([-r + np.sqrt(0.96 + 0.8), r + np.sqrt(0.96 + 0.8)])
    np.testing.assert_allclose([g.frequency_rad_s for g in mi.gain_crossovers], w, rtol=1e-10)
    _, pm_inv, _, _, wc_inv, _ = ct.stability_margins(ct.tf(den, num), returnall=True)
    np.testing.assert_allclose(wc_inv, w, rtol=1e-8)
    pm_expected = np.remainder(-np.array(pm_inv) + 180, 360) - 180
    np.testing.assert_allclose([g.phase_margin_deg for g in mi.gain_crossovers], pm_expected)
    assert mi.closed_loop_stable  # num + den = 0.5s² + 1.2s + 0.4
    assert mi.delay_s == 0.0  # |L(j∞)| = ∞: any dead time destabilises
    with pytest.raises(ValueError, match="give either"):
        loop_margins([[0.0]], [[1.0]], [[1.0]], num=[1.0], den=[1.0, 0.0])


def test_triple_integrator_has_no_phase_crossover_at_its_pole():
    # L = 0.5(s + 0.1)²/(s³(s + 5)): the −270° start is not a crossing at ω = 0.
    num = 0.5 * np.polymul([1, 0.1], [1, 0.1])
    den = np.polymul([1, 0, 0, 0], [1, 5])
    m = loop_margins(*ss(num, den))
    gm, pm, _, w180, _, _ = ct.stability_margins(ct.tf(num, den), returnall=True)
    assert m.gain_db == pytest.approx(20 * np.log10(gm[0]), abs=1e-6)
    assert m.phase_deg == pytest.approx(pm[0], abs=1e-6)
    assert [p.frequency_rad_s for p in m.phase_crossovers] == pytest.approx(list(w180))


# --- the loop of a block: its running state -------------------------------------------------


def test_discrete_pid_loop_is_linearised_in_its_running_state():
    # Without x_controller, the PID's derivative must be *started*: the loop transfer is
    # [kp + ki T/(1 − z⁻¹) + kd (1 − α)(1 − z⁻¹)/(T (1 − αz⁻¹))]·β/(z − a), α = Tf/(Tf + T).
    motor = DiscreteMotor()
    T = motor.period
    config = PidConfig(kp=0.5, ki=2.0, kd=0.05, derivative_filter=0.02)
    spec = LoopSpec(
        plant=Plant(motor),
        controller=DiscretePid(config, period=T),
        x_plant=[0.0],
        u_plant=[0.0],
        controller_input="measurement",
        reference_input="reference",
        reference=[0.0],
    )
    loop = LinearLoop.from_spec(spec)
    alpha = config.derivative_filter / (config.derivative_filter + T)
    z = np.exp(1j * np.array([0.3, 3.0, 30.0, 150.0]) * T)
    pid = (
        config.kp
        + config.ki * T / (1 - 1 / z)
        + config.kd * (1 - alpha) * (1 - 1 / z) / (T * (1 - alpha / z))
    )
    expected = pid * motor.beta / (z - motor.alpha)
    A, B, C, D = loop.loop_transfer()
    got = [(C @ np.linalg.solve(zk * np.eye(A.shape[0]) - A, B))[0, 0] + D[0, 0] for zk in z]
    np.testing.assert_allclose(got, expected, rtol=1e-9)


def test_pid_loop_at_a_nonzero_operating_point():
    # Motor held at ω = 2 rad/s by a saturated PID (|u| ≤ 2, u_op = aω/b = 1): the running
    # state (integral holding u_op, derivative filter settled on −y) keeps the PID linear;
    # a zero state would put it deep in saturation (derivative −ω/T_f) and L = 0.
    a, b = 5.0, 10.0
    config = PidConfig(kp=0.5, ki=3.0, kd=0.05, derivative_filter=0.01, u_min=-2.0, u_max=2.0)
    spec = LoopSpec(
        plant=Plant(DcMotor(a=a, b=b)),
        controller=Pid(config),
        x_plant=[2.0],
        u_plant=[a * 2.0 / b],
        controller_input="measurement",
        reference_input="reference",
        reference=[2.0],
    )
    report, _ = analyze(spec)
    s = ct.tf("s")
    L = (config.kp + config.ki / s + config.kd * s / (config.derivative_filter * s + 1)) * (
        b / (s + a)
    )
    _, pm, _, _, wc, _ = ct.stability_margins(L, returnall=True)
    assert report["margins"]["gain_crossover_rad_s"] == pytest.approx(wc[0], rel=1e-8)
    assert report["margins"]["phase_deg"] == pytest.approx(pm[0], abs=1e-6)
    assert report["stable"] is True


# --- clear errors ---------------------------------------------------------------------------


@pytest.mark.parametrize("period", [0.0, -0.1])
def test_a_period_that_is_not_positive_is_an_error(period):
    A, B = np.array([[0.5]]), np.array([[1.0]])
    for call in (
        lambda: poles(A, period),
        lambda: is_stable(A, period),
        lambda: is_stabilizable(A, B, period),
        lambda: loop_margins(A, B, [[1.0]], period=period),
    ):
        with pytest.raises(ValueError, match="period must be finite and > 0; found"):
            call()


def _step_with_a_nan():
    t = np.linspace(0.0, 1.0, 11)
    y = 1 - np.exp(-5 * t)
    y[4] = np.nan
    return step_metrics(t, y, 1.0)


def _kalman_without_noise():
    return TimeVaryingKalmanFilter(
        np.eye(2), np.ones((2, 1)), [[1.0, 0.0]], np.eye(2), [[0.0]],
        period=0.1, x0=np.zeros(2), P0=np.zeros((2, 2)),
    )  # fmt: skip


def _analyze_with_a_wrong_state_size():
    spec = LoopSpec(
        plant=Plant(DcMotor()),
        controller=Pid(PidConfig(kp=1.0)),
        x_plant=[0.0, 0.0],
        u_plant=[0.0],
        controller_input="measurement",
        reference_input="reference",
        reference=[0.0],
    )
    return analyze(spec)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (
            lambda: loop_margins(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[2.0]]),
            "A has no states: L is the static gain D = 2",
        ),
        (lambda: loop_margins(num=[2.0], den=[1.0]), "static gain 2"),
        (lambda: loop_margins([[0.0]], [[1.0]], [[1.0]], delay_s=-1.0), "delay_s must be"),
        (_step_with_a_nan, r"y must be finite; found nan at index 4"),
        (_kalman_without_noise, "V must be symmetric positive definite"),
        (_analyze_with_a_wrong_state_size, r"x_plant must have shape \(1,\) for .*found \(2,\)"),
    ],
)
def test_errors_name_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()
