"""Linear analysis against closed forms and independent oracles (scipy, python-control)."""

import control as ct
import numpy as np
import pytest
import scipy.signal

from modelfirst.analysis.linear import (
    controllability_matrix,
    discretize,
    is_detectable,
    is_stabilizable,
    is_stable,
    observability_matrix,
    poles,
    uncontrollable_modes,
    unobservable_modes,
)
from modelfirst.analysis.margins import loop_margins
from modelfirst.analysis.response import (
    second_order_overshoot,
    second_order_settling_time,
    step_metrics,
)


def random_system(rng, n=4, m=1, p=1):
    A = rng.normal(size=(n, n))
    A -= (np.abs(np.linalg.eigvals(A).real).max() + 0.5) * np.eye(n)  # stable
    return A, rng.normal(size=(n, m)), rng.normal(size=(p, n))


def test_zoh_discretisation_is_step_invariant(rng):
    # scipy's own test idea: the sampled continuous step response equals the
    # discrete step response of the ZOH model, to integration accuracy.
    A, B, C = random_system(rng)
    T = 0.1
    Ad, Bd = discretize(A, B, T)
    t = np.arange(40) * T
    _, y_cont, _ = scipy.signal.lsim((A, B, C, np.zeros((1, 1))), np.ones(40), t)
    x, y_disc = np.zeros(4), []
    for _ in range(40):
        y_disc.append(C @ x)
        x = Ad @ x + Bd[:, 0]
    np.testing.assert_allclose(np.ravel(y_disc), y_cont, atol=1e-6)


def test_discrete_poles_are_exponentials_of_continuous_poles(rng):
    A, B, _ = random_system(rng, n=5)
    Ad, _ = discretize(A, B, 0.05)
    expected = np.sort_complex(np.exp(np.linalg.eigvals(A) * 0.05))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(Ad)), expected, atol=1e-10)


def test_euler_discretisation():
    A, B = np.array([[0.0, 1.0], [-2.0, -3.0]]), np.array([[0.0], [1.0]])
    Ad, Bd = discretize(A, B, 0.01, method="euler")
    np.testing.assert_allclose(Ad, np.eye(2) + 0.01 * A)
    np.testing.assert_allclose(Bd, 0.01 * B)
    with pytest.raises(ValueError, match="unknown method 'tustin'; valid: zoh, euler"):
        discretize(A, B, 0.01, method="tustin")


def test_poles_damping_and_frequency_match_python_control(rng):
    for _ in range(5):
        A, B, C = random_system(rng, n=4)
        wn, zeta, eig = ct.damp(ct.ss(A, B, C, 0), doprint=False)
        ours = poles(A)
        order = np.argsort(eig.real + 1e-9 * eig.imag)
        np.testing.assert_allclose(
            sorted(p.natural_frequency for p in ours), sorted(wn[order]), rtol=1e-10
        )
        np.testing.assert_allclose(sorted(p.damping for p in ours), sorted(zeta), rtol=1e-10)


def test_second_order_pole_reading():
    zeta, wn = 0.3, 4.0
    A = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    for p in poles(A):
        assert p.damping == pytest.approx(zeta)
        assert p.natural_frequency == pytest.approx(wn)
        assert p.time_constant == pytest.approx(1 / (zeta * wn))
    # Discrete: z = e^{sT} read back as the same s.
    T = 0.02
    Ad, _ = discretize(A, np.zeros((2, 1)), T)
    for p in poles(Ad, period=T):
        assert p.damping == pytest.approx(zeta)
        assert p.natural_frequency == pytest.approx(wn)


def test_stability_verdicts():
    assert is_stable(np.diag([-1.0, -0.1]))
    assert not is_stable(np.diag([-1.0, 0.0]))
    assert is_stable(np.diag([0.5, -0.99]), period=0.1)
    assert not is_stable(np.diag([0.5, 1.0]), period=0.1)


def test_ranks_match_python_control(rng):
    A, B, C = random_system(rng, n=5, m=2, p=2)
    np.testing.assert_allclose(controllability_matrix(A, B), ct.ctrb(A, B))
    np.testing.assert_allclose(observability_matrix(A, C), ct.obsv(A, C))


def test_pbh_names_the_uncontrollable_and_unobservable_modes():
    # Mode −2 is not driven by u; mode +1 is not seen by y.
    A = np.diag([-2.0, 1.0, -3.0])
    B = np.array([[0.0], [1.0], [1.0]])
    C = np.array([[1.0, 0.0, 1.0]])
    assert uncontrollable_modes(A, B) == [pytest.approx(-2.0)]
    assert unobservable_modes(A, C) == [pytest.approx(1.0)]
    assert is_stabilizable(A, B)  # the uncontrollable mode is stable
    assert not is_detectable(A, C)  # the unseen mode is unstable
    assert np.linalg.matrix_rank(controllability_matrix(A, B)) == 2


def test_step_metrics_on_an_exact_second_order_response():
    zeta, wn = 0.4, 3.0
    sys = ct.ss([[0, 1], [-(wn**2), -2 * zeta * wn]], [[0], [wn**2]], [[1, 0]], 0)
    t = np.linspace(0, 10, 20001)
    _, y = ct.step_response(sys, t)
    m = step_metrics(t, y, 1.0)
    assert m.overshoot_percent == pytest.approx(second_order_overshoot(zeta), rel=1e-4)
    assert m.peak_time_s == pytest.approx(np.pi / (wn * np.sqrt(1 - zeta**2)), abs=1e-3)
    # 4/(ζω_n) is where the *envelope* enters the 2 % band; the response itself
    # enters earlier (2.80 s vs 3.33 s here), so the estimate is an upper bound.
    assert 0.75 * second_order_settling_time(zeta, wn) < m.settling_time_s
    assert m.settling_time_s <= second_order_settling_time(zeta, wn)
    assert m.static_error == pytest.approx(0.0, abs=1e-5)  # residual e^{−ζω_n·10} ≈ 6e-6


def test_step_metrics_first_order_rise_time_is_tau_ln9():
    t = np.linspace(0, 10, 100001)  # settled: e^{-20}
    y = 2.0 * (1 - np.exp(-t / 0.5))
    m = step_metrics(t, y, 3.0)
    assert m.rise_time_s == pytest.approx(0.5 * np.log(9), rel=1e-4)
    assert m.overshoot_percent == 0.0
    assert m.static_error_ratio == pytest.approx(1 / 3, rel=1e-4)


def test_margins_match_python_control_on_random_continuous_loops():
    np.random.seed(3)  # noqa: NPY002  (python-control's rss draws from numpy's global RNG)
    for _ in range(25):
        sys = ct.rss(4, 1, 1, strictly_proper=True)
        sys = ct.ss(sys.A, sys.B, 5 * sys.C, 0)
        gm, pm, _, _, _, _ = ct.stability_margins(sys)
        ours = loop_margins(sys.A, sys.B, sys.C, sys.D)
        expected_db = 20 * np.log10(gm) if np.isfinite(gm) else np.inf
        assert ours.gain_db == pytest.approx(expected_db, abs=1e-6)
        assert ours.phase_deg == pytest.approx(pm, abs=1e-6)


def test_margins_match_python_control_on_random_discrete_loops():
    # python-control ignores the real-axis crossing at the Nyquist frequency
    # (z = −1); we count it, as the Nyquist criterion does: accept either.
    np.random.seed(4)  # noqa: NPY002
    for _ in range(25):
        sys = ct.drss(3, 1, 1)
        sys = ct.ss(sys.A, sys.B, 3 * sys.C, 0, 0.1)
        GM, *_ = ct.stability_margins(sys, returnall=True)
        ours = loop_margins(sys.A, sys.B, sys.C, sys.D, period=0.1)
        nyquist = complex(sys(-1.0))
        candidates = [20 * np.log10(g) for g in GM if np.isfinite(g)]
        if nyquist.real < 0:
            candidates.append(-20 * np.log10(abs(nyquist)))
        if np.isfinite(ours.gain_db):
            assert min(abs(c - ours.gain_db) for c in candidates) < 1e-6
        else:
            assert not candidates
        pm = ct.stability_margins(sys)[1]
        assert ours.phase_deg == pytest.approx(pm, abs=1e-6)


def test_integrator_loop_delay_margin_closed_form():
    # L = k/s: crossover ω = k, phase margin 90°, delay margin π/(2k).
    k = 4.0
    m = loop_margins([[0.0]], [[1.0]], [[k]])
    assert m.phase_deg == pytest.approx(90.0)
    assert m.gain_crossover_rad_s == pytest.approx(k)
    assert m.delay_s == pytest.approx(np.pi / (2 * k))
    assert m.gain_db == np.inf


def test_bad_shapes_are_reported_with_expected_and_found():
    with pytest.raises(
        ValueError, match=r"Incompatible dimensions of B; expected \(2, n\) but found \(3, 1\)"
    ):
        discretize(np.eye(2), np.ones((3, 1)), 0.1)
    with pytest.raises(ValueError, match="A must be square"):
        poles(np.ones((2, 3)))
    with pytest.raises(ValueError, match="SISO"):
        loop_margins(np.eye(2), np.eye(2), np.eye(2))
