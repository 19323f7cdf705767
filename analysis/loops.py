r"""A feedback loop as the analysis sees it: plant + controller linearised at an
operating point, closed, broken at the plant input, and delayed.

The plant :math:`(A, B, C, D{=}0)` maps ``u`` to the measurement ``y``; the
controller :math:`(A_k, B_k, C_k, D_k)` maps ``y`` to ``u`` (its own sign:
a state feedback has :math:`D_k = -K`), and optionally a reference ``r``
through :math:`(B_r, D_r)`. Both come from Drake's linearisation of the real
blocks, looked up by port name.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from modelfirst.analysis.linear import (
    is_stable,
    linearize,
    poles,
    uncontrollable_modes,
    unobservable_modes,
)
from modelfirst.analysis.margins import loop_margins


@dataclass(frozen=True)
class LoopSpec:
    """What a scenario declares about its loop (Drake systems + port names + operating point)."""

    plant: object
    controller: object
    x_plant: np.ndarray
    u_plant: np.ndarray
    plant_input: str = "control"
    plant_output: str = "state"
    controller_input: str = "state"
    controller_output: str = "control"
    x_controller: np.ndarray | None = None
    reference_input: str | None = None
    reference: np.ndarray | None = None
    fixed_inputs: dict = field(default_factory=dict)
    output_index: int = 0  # which measurement the step response shows

    # ``x_controller=None``: the controller's running state at the operating point,
    # ``controller.operating_state(inputs, control)`` when the block defines it (PIDs
    # do: settled derivative, integral holding u_plant), else its default state.


def _abcd(linear):
    return linear.A(), linear.B(), linear.C(), linear.D()


def _controller_state(spec: LoopSpec, fixed: dict, y_op) -> np.ndarray:
    """``spec.x_controller``, or the controller's running state at the operating point."""
    if spec.x_controller is not None:
        return np.asarray(spec.x_controller, float).reshape(-1)
    controller = spec.controller
    if hasattr(controller, "operating_state"):
        inputs = {name: np.asarray(value, float) for name, value in fixed.items()}
        inputs[spec.controller_input] = np.asarray(y_op, float)
        return np.asarray(controller.operating_state(inputs, spec.u_plant), float).reshape(-1)
    context = controller.CreateDefaultContext()
    if context.num_continuous_states():
        return context.get_continuous_state_vector().CopyToVector()
    groups = range(context.num_discrete_state_groups())
    parts = [context.get_discrete_state(i).CopyToVector() for i in groups]
    return np.concatenate(parts) if parts else np.zeros(0)


def _period(system) -> float | None:
    period = system.time_period() if hasattr(system, "time_period") else 0.0
    return period or None


@dataclass
class LinearLoop:
    plant: tuple
    controller: tuple
    reference: tuple | None  # (B_r, D_r) of the controller
    period: float | None
    output_index: int = 0

    @classmethod
    def from_spec(cls, spec: LoopSpec) -> LinearLoop:
        plant = linearize(
            spec.plant,
            spec.x_plant,
            spec.u_plant,
            input_port=spec.plant_input,
            output_port=spec.plant_output,
            equilibrium=False,
            x_name="x_plant",
            u_name="u_plant",
        )
        if np.any(plant.D() != 0):
            raise ValueError("the plant output feeds through its input; break the loop elsewhere")
        y_op = plant.C() @ np.asarray(spec.x_plant, float).reshape(-1) + plant.y0()
        fixed = dict(spec.fixed_inputs)
        if spec.reference_input is not None:
            fixed[spec.reference_input] = spec.reference
        xk = _controller_state(spec, fixed, y_op)

        def controller_wrt(port, others):
            return linearize(
                spec.controller,
                xk,
                y_op if port == spec.controller_input else spec.reference,
                input_port=port,
                output_port=spec.controller_output,
                fixed_inputs=others,
                equilibrium=False,
                x_name="x_controller",
                u_name=(
                    "reference"
                    if port == spec.reference_input
                    else f"the plant output {spec.plant_output!r} read by {port!r}"
                ),
            )

        ctrl = controller_wrt(
            spec.controller_input,
            {k: v for k, v in fixed.items() if k != spec.controller_input},
        )
        reference = None
        if spec.reference_input is not None:
            others = {k: v for k, v in fixed.items() if k != spec.reference_input}
            others[spec.controller_input] = y_op
            ref = controller_wrt(spec.reference_input, others)
            reference = (ref.B(), ref.D())
        # A stateless controller (static gain) adopts the plant's time base.
        periods = {_period(plant)} if xk.size == 0 else {_period(plant), _period(ctrl)}
        if len(periods) != 1:
            found = ", ".join(sorted(map(str, periods)))
            raise ValueError(f"plant and controller must share a time base; found periods {found}")
        return cls(_abcd(plant), _abcd(ctrl), reference, periods.pop(), spec.output_index)

    # --- closed loop -------------------------------------------------------------

    def closed_loop(self):
        """(A_cl, B_r_cl, C_cl) of the closed loop: state (x, x_k), input r, output y."""
        A, B, C, _ = self.plant
        Ak, Bk, Ck, Dk = self.controller
        A_cl = np.block([[A + B @ Dk @ C, B @ Ck], [Bk @ C, Ak]])
        C_cl = np.hstack([C, np.zeros((C.shape[0], Ak.shape[0]))])
        if self.reference is None:
            return A_cl, None, C_cl
        Br, Dr = self.reference
        return A_cl, np.vstack([B @ Dr, Br]), C_cl

    def loop_transfer(self):
        """L = −K(s)P(s) broken at the plant input, as (A, B, C, D): closed loop = 1/(1+L)."""
        A, B, C, _ = self.plant
        Ak, Bk, Ck, Dk = self.controller
        n, nk = A.shape[0], Ak.shape[0]
        A_L = np.block([[A, np.zeros((n, nk))], [Bk @ C, Ak]])
        B_L = np.vstack([B, np.zeros((nk, B.shape[1]))])
        C_L = -np.hstack([Dk @ C, Ck])
        return A_L, B_L, C_L, np.zeros((C_L.shape[0], B.shape[1]))

    def delayed_closed_loop(self, delay_steps: int) -> np.ndarray:
        r"""Discrete closed loop with the measurement delayed by d samples.

        The state is augmented with d copies :math:`(y_{k-1}, …, y_{k-d})`
        and the controller reads :math:`y_{k-d}`.
        """
        if self.period is None:
            raise ValueError("delay analysis needs a discrete-time loop")
        if delay_steps == 0:
            return self.closed_loop()[0]
        A, B, C, _ = self.plant
        Ak, Bk, Ck, Dk = self.controller
        n, nk, p, d = A.shape[0], Ak.shape[0], C.shape[0], delay_steps
        size = n + nk + d * p
        M = np.zeros((size, size))
        last = slice(n + nk + (d - 1) * p, size)
        M[:n, :n] = A
        M[:n, n : n + nk] = B @ Ck
        M[:n, last] = B @ Dk
        M[n : n + nk, n : n + nk] = Ak
        M[n : n + nk, last] = Bk
        M[n + nk : n + nk + p, :n] = C  # y_{k} enters the buffer
        for i in range(1, d):
            rows = slice(n + nk + i * p, n + nk + (i + 1) * p)
            cols = slice(n + nk + (i - 1) * p, n + nk + i * p)
            M[rows, cols] = np.eye(p)
        return M


def critical_delay(loop: LinearLoop, max_steps: int = 200):
    """Smallest measurement delay (in samples) that destabilises the loop, and the
    spectral radius for every delay tried: (d_crit or None, radii)."""
    radii = []
    for d in range(max_steps + 1):
        radius = float(np.abs(np.linalg.eigvals(loop.delayed_closed_loop(d))).max())
        radii.append(radius)
        if radius >= 1.0:
            return d, radii
    return None, radii


@dataclass(frozen=True)
class EstimatorSpec:
    """An observer on a discrete (A, B, C) model with gain L: error dynamics A − L C."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    L: np.ndarray
    period: float | None
    output_index: int = 0  # which error component the response shows

    def closed_loop(self):
        """(A − L C, no input, identity): the estimation-error dynamics."""
        return self.A - self.L @ self.C, None, np.eye(self.A.shape[0])


def _report(A_cl, plant, period) -> dict:
    A, B, C = plant
    unctrl = uncontrollable_modes(A, B)
    unobs = unobservable_modes(A, C)
    return {
        "period_s": period,
        "poles": [p.as_dict() for p in poles(A_cl, period)],
        "stable": is_stable(A_cl, period),
        "open_loop_poles": [p.as_dict() for p in poles(A, period)],
        "controllable": not unctrl,
        "observable": not unobs,
        "uncontrollable_modes": [{"re": m.real, "im": m.imag} for m in unctrl],
        "unobservable_modes": [{"re": m.real, "im": m.imag} for m in unobs],
    }


def analyze(spec: LoopSpec | EstimatorSpec):
    """Poles, stability, controllability/observability (PBH) and, for a loop with one
    input, margins. Returns (JSON-ready dict, LinearLoop or the EstimatorSpec)."""
    if isinstance(spec, EstimatorSpec):
        return _report(spec.closed_loop()[0], (spec.A, spec.B, spec.C), spec.period), spec
    loop = LinearLoop.from_spec(spec)
    A, B, C, _ = loop.plant
    result = _report(loop.closed_loop()[0], (A, B, C), loop.period)
    if B.shape[1] == 1:
        result["margins"] = loop_margins(*loop.loop_transfer(), period=loop.period).as_dict()
    return result, loop
