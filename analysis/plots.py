"""Figures of a loop analysis: pole map, closed-loop response, Bode and Nyquist, the basin
of attraction (a slice with the SOS set, the rays) and trajectories from its edge."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import scipy.signal

from modelfirst.analysis.margins import FrequencyResponse


def pole_map(poles: list[dict], period: float | None, *, open_loop: list[dict] | None = None):
    fig, ax = plt.subplots(figsize=(5, 4.5))
    if period is not None:
        circle = np.linspace(0, 2 * np.pi, 400)
        ax.plot(np.cos(circle), np.sin(circle), "k:", lw=1, label="|z| = 1")
    else:
        ax.axvline(0.0, color="k", ls=":", lw=1)
    if open_loop:
        ax.plot(
            [p["re"] for p in open_loop], [p["im"] for p in open_loop], "x", ms=9, label="open loop"
        )
    ax.plot(
        [p["re"] for p in poles],
        [p["im"] for p in poles],
        "o",
        mfc="none",
        ms=9,
        label="closed loop",
    )
    ax.set(xlabel="Re", ylabel="Im", title="Poles" + (" (z-plane)" if period else " (s-plane)"))
    ax.grid(True)
    ax.legend()
    return fig


def closed_loop_response(A_cl, B_r, C_cl, period, output_index=0, x0=None, horizon=None):
    """Step response from the reference (if any) or the response from ``x0``: (t, y)."""
    eig = np.linalg.eigvals(A_cl)
    if period is not None:
        eig = np.log(eig[eig != 0].astype(complex)) / period
    slow = np.abs(eig.real[eig.real < -1e-9])
    horizon = horizon or (8.0 / slow.min() if slow.size else 10.0)
    n = A_cl.shape[0]
    B = B_r if B_r is not None else np.zeros((n, 1))
    u_level = 1.0 if B_r is not None else 0.0
    C = C_cl[output_index : output_index + 1]
    D = np.zeros((1, B.shape[1]))
    x0 = np.zeros(n) if x0 is None else x0
    if period is None:
        t = np.linspace(0.0, horizon, 1000)
        _, y, _ = scipy.signal.lsim(
            (A_cl, B, C, D), np.full((t.size, B.shape[1]), u_level), t, X0=x0
        )
    else:
        steps = int(np.ceil(horizon / period))
        t = np.arange(steps) * period
        _, y, _ = scipy.signal.dlsim(
            (A_cl, B, C, D, period), np.full((steps, B.shape[1]), u_level), t, x0=x0
        )
    return t, np.ravel(y)


def response_figure(t, y, *, step: bool):
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, y, drawstyle="steps-post" if len(t) < 400 else "default")
    ax.set(
        xlabel="t [s]",
        ylabel="output",
        title="Closed-loop step response" if step else "Closed-loop response to an initial offset",
    )
    ax.grid(True)
    return fig


def bode_nyquist(A, B, C, D, period):
    response = FrequencyResponse(A, B, C, D, period)
    w = response.grid(800)
    L = response(w)
    fig, (mag, phase, nyq) = plt.subplots(1, 3, figsize=(13, 3.8))
    mag.semilogx(w, 20 * np.log10(np.abs(L)))
    mag.axhline(0, color="k", ls=":")
    mag.set(xlabel="ω [rad/s]", ylabel="|L| [dB]", title="Bode: magnitude")
    phase.semilogx(w, np.rad2deg(np.unwrap(np.angle(L))))
    phase.axhline(-180, color="k", ls=":")
    phase.set(xlabel="ω [rad/s]", ylabel="∠L [deg]", title="Bode: phase")
    nyq.plot(L.real, L.imag, label="ω > 0")
    nyq.plot(L.real, -L.imag, "--", label="ω < 0")
    nyq.plot([-1], [0], "r+", ms=12)
    lim = max(2.0, min(10.0, float(np.abs(L).max())))
    nyq.set(xlim=(-lim, lim), ylim=(-lim, lim), xlabel="Re L", ylabel="Im L", title="Nyquist")
    nyq.legend()
    for ax in (mag, phase, nyq):
        ax.grid(True)
    fig.tight_layout()
    return fig


def _ellipse_slice(P, level, axes, points: int = 400):
    """Boundary (points, 2) of {δx : δxᵀPδx ≤ ρ} in the plane of ``axes`` through x_op."""
    sub = P[np.ix_(axes, axes)] / level
    L = np.linalg.cholesky(sub)
    angle = np.linspace(0, 2 * np.pi, points)
    return np.linalg.solve(L.T, np.vstack([np.cos(angle), np.sin(angle)])).T


def basin_figure(report: dict, names):
    """The sampled basin's slice (converged / not) with the SOS certificate's ellipse in
    the same plane, and the ray half-widths along every axis (sampled vs certified)."""
    image = report["arrays"]["slice"]
    i, j = image["axes"]
    sos, sampled = report["sos"], report["sampled"]
    x_op = np.asarray(sos["x_op"])
    fig, (ax, bars) = plt.subplots(1, 2, figsize=(11, 4.5), width_ratios=[1.2, 1])
    a, b = image["a"] + x_op[i], image["b"] + x_op[j]
    ax.pcolormesh(a, b, image["converged"], cmap="Greens", vmin=-0.5, vmax=1.5, shading="auto")
    boundary = _ellipse_slice(np.asarray(sos["lyapunov_matrix"]), sos["level"], [i, j])
    ax.plot(boundary[:, 0] + x_op[i], boundary[:, 1] + x_op[j], "m-", lw=2, label="SOS set")
    ax.plot(x_op[i], x_op[j], "k+", ms=10)
    ax.set(xlabel=names[i], ylabel=names[j], title="Basin slice (green: converges)")
    ax.legend(loc="upper right")
    n = len(x_op)
    k = np.arange(n)
    plus, minus = np.asarray(sampled["ray_halfwidths"]["plus"]), sampled["ray_halfwidths"]["minus"]
    bars.bar(k - 0.2, plus, 0.2, label="sampled, +axis")
    bars.bar(k, minus, 0.2, label="sampled, −axis")
    bars.bar(k + 0.2, sos["half_widths"], 0.2, label="certified (SOS)")
    bars.set_xticks(k, names, rotation=20)
    bars.set(ylabel="half-width [state units]", title="Along each axis from x_op")
    bars.legend()
    bars.grid(True, axis="y")
    fig.tight_layout()
    return fig


def boundary_trajectories(t, trajectories, index: int, x_op_value: float, name: str, labels):
    """State ``index`` along trajectories started just inside and just outside the
    sampled basin's boundary."""
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for path, label in zip(trajectories, labels, strict=True):
        ax.plot(t, path[:, index] - x_op_value, label=label)
    ax.axhline(0.0, color="k", ls=":", lw=1)
    ax.set(xlabel="t [s]", ylabel=f"{name} − operating point", title="From the basin's edge")
    ax.grid(True)
    ax.legend()
    fig.tight_layout()
    return fig
