"""Wheel encoders and exact-arc differential-drive odometry."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.numerics import is_float_array, stack
from modelfirst.systems.plants.unicycle import Unicycle
from modelfirst.systems.validation import check_batch, check_positive, check_vector


def odometry_step(pose, ticks_left, ticks_right, *, ticks_per_rev, wheel_radius, track_width):
    r"""New pose after the wheels turned by the given encoder ticks (exact arc).

    With :math:`d = (d_L + d_R)/2` and :math:`\Delta\theta = (d_R - d_L)/W`, the
    robot moves on an arc of radius :math:`d/\Delta\theta`:

    .. math::

        \Delta x = d\,\mathrm{sinc}\!\left(\tfrac{\Delta\theta}{2}\right)
                   \cos\!\left(\theta + \tfrac{\Delta\theta}{2}\right),\quad
        \Delta y = d\,\mathrm{sinc}\!\left(\tfrac{\Delta\theta}{2}\right)
                   \sin\!\left(\theta + \tfrac{\Delta\theta}{2}\right)

    with :math:`\mathrm{sinc}\,u = \sin u / u`: identical to
    :math:`R(\sin(\theta+\Delta\theta) - \sin\theta)` on an arc, and exact (no
    division) on a straight line and for a turn in place.

    ``pose`` is ``(x, y, θ)`` or a batch ``(N, 3)``; ticks are scalars or
    ``(N,)`` and may be fractional. Returns the new pose(s).
    """
    pose = check_batch("pose", pose, 3)
    scale = 2.0 * np.pi * wheel_radius / ticks_per_rev
    d_left, d_right = scale * np.asarray(ticks_left), scale * np.asarray(ticks_right)
    d = 0.5 * (d_left + d_right)
    dtheta = (d_right - d_left) / track_width
    chord = d * np.sinc(dtheta / (2.0 * np.pi))
    heading = pose[..., 2] + 0.5 * dtheta
    return stack(
        pose[..., 0] + chord * np.cos(heading),
        pose[..., 1] + chord * np.sin(heading),
        pose[..., 2] + dtheta,
    )


class WheelOdometry(LeafSystem):
    """Quantising wheel encoders and exact-arc odometry for a differential drive.

    .. pydrake_system::

        name: WheelOdometry
        input_ports:
        - wheel_speeds
        output_ports:
        - pose
        - ticks

    The wheel angles are integrated in continuous state from ``wheel_speeds``
    ``(ω_L, ω_R)`` [rad/s] (exact between samples). Every ``period`` [s] the
    encoders are read as whole ticks (``floor(angle / 2π · ticks_per_rev)``) and
    the pose estimate advances by :func:`odometry_step` on the tick increments.

    Outputs: ``pose`` (x [m], y [m], θ [rad]) estimate, ``ticks`` (left, right)
    counts. Non-finite wheel speeds are integrated as zero (the encoder does
    not move), so a faulty input never poisons the estimate.

    Parameters
    ----------
    robot : Unicycle
        Wheel radius and track width of the odometry model.
    ticks_per_rev : int
        Encoder resolution [ticks per wheel revolution].
    period : float
        Encoder sampling period [s].
    initial_pose : array-like, shape (3,)
        Pose estimate at t = 0.
    """

    DEFAULT_PERIOD = 1.0 / 64.0

    def __init__(
        self, robot: Unicycle, *, ticks_per_rev=1024, period=DEFAULT_PERIOD, initial_pose=None
    ):
        super().__init__()
        if not isinstance(robot, Unicycle):
            raise TypeError(f"robot must be a Unicycle; found {type(robot).__name__}")
        if (
            isinstance(ticks_per_rev, bool)
            or not isinstance(ticks_per_rev, int)
            or ticks_per_rev < 1
        ):
            raise ValueError(f"ticks_per_rev must be a positive integer; found {ticks_per_rev!r}")
        self._robot = robot
        self._ticks_per_rev = ticks_per_rev
        pose0 = (
            np.zeros(3) if initial_pose is None else check_vector("initial_pose", initial_pose, 3)
        )
        self._speeds = self.DeclareVectorInputPort("wheel_speeds", 2)
        self.DeclareContinuousState(2)
        self._estimate = self.DeclareDiscreteState(BasicVector(np.concatenate([pose0, [0.0, 0.0]])))
        self.DeclarePeriodicDiscreteUpdateEvent(check_positive("period", period), 0.0, self._read)
        self.DeclareVectorOutputPort(
            "pose", 3, self._calc_pose, prerequisites_of_calc={self.xd_ticket()}
        )
        self.DeclareVectorOutputPort(
            "ticks", 2, self._calc_ticks, prerequisites_of_calc={self.xd_ticket()}
        )

    def _ticks(self, context):
        angles = context.get_continuous_state_vector().CopyToVector()
        return np.floor(angles / (2.0 * np.pi) * self._ticks_per_rev)

    def DoCalcTimeDerivatives(self, context, derivatives):
        speeds = self._speeds.Eval(context)
        if is_float_array(speeds) and not np.all(np.isfinite(speeds)):
            speeds = np.zeros(2)
        derivatives.get_mutable_vector().SetFromVector(speeds)

    def _read(self, context, discrete_state):
        state = context.get_discrete_state(self._estimate).CopyToVector()
        ticks = self._ticks(context)
        step = ticks - state[3:]
        pose = odometry_step(
            state[:3],
            step[0],
            step[1],
            ticks_per_rev=self._ticks_per_rev,
            wheel_radius=self._robot.wheel_radius,
            track_width=self._robot.track_width,
        )
        discrete_state.get_mutable_vector(self._estimate).SetFromVector(
            np.concatenate([pose, ticks])
        )

    def _calc_pose(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._estimate).CopyToVector()[:3])

    def _calc_ticks(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._estimate).CopyToVector()[3:])
