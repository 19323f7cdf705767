r"""LTV MPC for a differential-drive robot tracking a timed path.

Along the reference :math:`(x_r, y_r, \theta_r)(t)` with feed-forward
:math:`v_r = \|\dot p_r\|,\ \omega_r = \dot\theta_r`, the sampled tracking
error :math:`e = x - x_r` (heading wrapped) obeys, linearised at each step of
the horizon,

.. math::

    e_{k+1} = A_k e_k + B_k\,\delta u_k,\quad
    A_k = I + T\begin{bmatrix}0&0&-v_r\sin\theta_r\\0&0&v_r\cos\theta_r\\0&0&0\end{bmatrix},\quad
    B_k = T\begin{bmatrix}\cos\theta_r&0\\\sin\theta_r&0\\0&1\end{bmatrix}

with :math:`u = u_r + \delta u`. The QP (sparse: inputs and errors as
variables, dynamics as equalities) keeps |v| ≤ v_max, |ω| ≤ ω_max and the
accelerations |Δv| ≤ a_max·T, |Δω| ≤ α_max·T; its shape is fixed, so one daqp
workspace (dual active set, started cold: exact) takes the step's dynamics and
bounds. Each solve is a function of the step's data only: two simulations are
bitwise identical.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.controllers.mpc import DaqpWorkspace, MpcConfig, MpcStatus, project_input
from modelfirst.systems.validation import as_matrix, check_positive


class UnicycleTrackingMpc(LeafSystem):
    """LTV MPC for :class:`~modelfirst.systems.plants.Unicycle` (command input).

    .. pydrake_system::

        name: UnicycleTrackingMpc
        input_ports:
        - pose
        output_ports:
        - command
        - status

    Parameters: ``reference`` (a Drake trajectory of (x, y, θ) [m, m, rad]
    over time [s]), ``period`` T [s], ``horizon`` N, weights Q (3×3) on the
    error and R (2×2) on δu, limits ``v_max`` [m/s], ``omega_max`` [rad/s],
    ``a_max`` [m/s²], ``alpha_max`` [rad/s²]. On a failed solve or a
    non-finite pose the feed-forward command, moved inside the speed and
    acceleration limits, is applied and ``status`` says ``FALLBACK``.
    """

    def __init__(
        self,
        reference,
        *,
        period: float,
        horizon: int = 20,
        Q=None,
        R=None,
        v_max: float = 0.5,
        omega_max: float = 2.0,
        a_max: float = 1.0,
        alpha_max: float = 4.0,
    ):
        super().__init__()
        self.reference = reference
        self.T = check_positive("period", period)
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive integer; found {horizon!r}")
        self.N = horizon
        self.Q = np.diag([10.0, 10.0, 1.0]) if Q is None else as_matrix("Q", Q, (3, 3))
        self.R = np.diag([0.1, 0.1]) if R is None else as_matrix("R", R, (2, 2))
        self.u_max = np.array(
            [check_positive("v_max", v_max), check_positive("omega_max", omega_max)]
        )
        self.du_max = self.T * np.array(
            [check_positive("a_max", a_max), check_positive("alpha_max", alpha_max)]
        )
        self._derivative = reference.derivative(1)
        self._pattern()
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._u = self.DeclareDiscreteState(BasicVector(np.zeros(2)))
        self._status = self.DeclareDiscreteState(BasicVector([float(MpcStatus.SOLVED)]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.T, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._u)
        self.DeclareStateOutputPort("status", self._status)
        structure = self._matrix(np.zeros((horizon + 1, 3)), np.ones((horizon + 1, 2)))
        equality = np.zeros(self._shape[0], bool)
        equality[4 * horizon :] = True
        self._workspace = DaqpWorkspace(self._P, structure, equality, MpcConfig())

    # --- QP structure -----------------------------------------------------------------

    def _pattern(self):
        """Fixed sparsity: z = [δu_0..δu_{N−1} (2N), e_1..e_N (3N)]; rows: δu box,
        Δu rate, dynamics; the dynamics values change each step (:meth:`_matrix`)."""
        N = self.N
        nu, ne = 2 * N, 3 * N
        rows, cols = [], []
        r = 0
        for i in range(nu):  # δu box
            rows.append(r + i)
            cols.append(i)
        r += nu
        for i in range(nu):  # rate: δu_k − δu_{k−1}
            rows.append(r + i)
            cols.append(i)
            if i >= 2:
                rows.append(r + i)
                cols.append(i - 2)
        r += nu
        self._dyn_start = len(rows)
        for k in range(N):  # e_{k+1} − A_k e_k − B_k δu_k = (A_0 e_0 when k = 0)
            base = r + 3 * k
            e_next, e_now, du = nu + 3 * k, nu + 3 * (k - 1), 2 * k
            for a in range(3):
                rows.append(base + a)
                cols.append(e_next + a)
            if k > 0:
                for a, b in ((0, 0), (1, 1), (2, 2), (0, 2), (1, 2)):
                    rows.append(base + a)
                    cols.append(e_now + b)
            for a, b in ((0, 0), (1, 0), (2, 1)):
                rows.append(base + a)
                cols.append(du + b)
        self._rows, self._cols = np.array(rows), np.array(cols)
        self._shape = (r + ne, nu + ne)
        diag = np.concatenate([np.tile(np.diag(self.R), N), np.tile(np.diag(self.Q), N)])
        self._P = np.diag(2 * diag)

    def _matrix(self, ref, u_ref):
        """The constraint matrix (dense) of the linearisation along ``ref``, ``u_ref``."""
        N, T = self.N, self.T
        values = [1.0] * (2 * N)
        for i in range(2 * N):
            values += [1.0] + ([-1.0] if i >= 2 else [])
        for k in range(N):
            v, theta = u_ref[k, 0], ref[k, 2]
            values += [1.0, 1.0, 1.0]
            if k > 0:
                values += [-1.0, -1.0, -1.0, T * v * np.sin(theta), -T * v * np.cos(theta)]
            values += [-T * np.cos(theta), -T * np.sin(theta), -T]
        A = np.zeros(self._shape)
        A[self._rows, self._cols] = values
        return A

    def preview(self, t):
        """Reference poses at t + kT (k = 0..N) and feed-forward inputs (v_r, ω_r)."""
        times = t + self.T * np.arange(self.N + 1)
        end = self.reference.end_time()
        times = np.minimum(times, end)
        poses = np.array([self.reference.value(s).ravel() for s in times])
        rates = np.array([self._derivative.value(s).ravel() for s in times])
        heading = np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
        v = np.einsum("ij,ij->i", rates[:, :2], heading)  # signed speed along the heading
        return poses, np.column_stack([v, rates[:, 2]])

    def _update(self, context, state):
        pose = self._pose.Eval(context)
        poses, u_ref = self.preview(context.get_time())
        u_prev = context.get_discrete_state(self._u).CopyToVector()
        command = project_input(u_ref[0], -self.u_max, self.u_max, self.du_max, u_prev)
        status = MpcStatus.FALLBACK
        if np.all(np.isfinite(pose)):
            error = pose - poses[0]
            error[2] = np.angle(np.exp(1j * error[2]))
            solution = self._solve(error, poses, u_ref, u_prev)
            if solution is not None:
                command = project_input(
                    u_ref[0] + solution[:2], -self.u_max, self.u_max, self.du_max, u_prev
                )
                status = MpcStatus.SOLVED
        state.get_mutable_discrete_state(self._u).SetFromVector(command)
        state.get_mutable_discrete_state(self._status).SetFromVector([float(status)])

    def _solve(self, e0, poses, u_ref, u_prev):
        N, T = self.N, self.T
        u_r = u_ref[:N]
        lo_box = (-self.u_max - u_r).ravel()
        hi_box = (self.u_max - u_r).ravel()
        # u_k − u_{k−1} = δu_k − δu_{k−1} + (u_r,k − u_r,k−1), with u_{−1} the applied input.
        offset = np.diff(np.vstack([u_prev, u_r]), axis=0)
        lo_rate = (-self.du_max - offset).ravel()
        hi_rate = (self.du_max - offset).ravel()
        v0, th0 = u_r[0, 0], poses[0, 2]
        A0 = np.eye(3) + T * np.array(
            [[0, 0, -v0 * np.sin(th0)], [0, 0, v0 * np.cos(th0)], [0, 0, 0]]
        )
        dyn = np.zeros(3 * N)
        dyn[:3] = A0 @ e0
        lo = np.concatenate([lo_box, lo_rate, dyn])
        hi = np.concatenate([hi_box, hi_rate, dyn])
        A = self._matrix(poses, u_r)
        z, _, status, _ = self._workspace.solve(np.zeros(self._shape[1]), lo, hi, A=A)
        return z if status == "solved" else None
