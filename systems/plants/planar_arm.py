"""Planar n-link arm: kinematics, 2-link inverse kinematics, and two plants.

* :class:`PlanarArm` — the kinematic arm, joint velocities in (``q̇ = u``),
  with forward kinematics, Jacobian, workspace bounds and analytic 2-link IK.
* :func:`MakePlanarArmMultibody` — the dynamic arm, a Drake ``MultibodyPlant``
  parsed from an inline URDF (point masses at the link tips, torque inputs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from modelfirst.systems.numerics import clip
from modelfirst.systems.plants.base import OutputSpec, PlantModel
from modelfirst.systems.validation import check_batch, check_positive, check_vector


class UnreachableError(ValueError):
    """An inverse-kinematics target outside the arm's workspace."""


@dataclass(frozen=True)
class PlanarArm(PlantModel):
    r"""Velocity-controlled planar arm with revolute joints.

    Joint angles are relative (``q_i`` measured from link ``i-1``), the base is
    at the origin, link 1 starts along +x for ``q_1 = 0``:

    .. math::

        p_{tip} = \sum_i l_i \begin{bmatrix}\cos(q_1+\dots+q_i)\\
                                           \sin(q_1+\dots+q_i)\end{bmatrix}

    Parameters
    ----------
    link_lengths : tuple of float
        ``l_i`` [m], one per joint.
    velocity_limit : float
        Joint speed limit [rad/s] applied to the input (inf: none).

    State ``q`` [rad], input ``control`` = joint velocities [rad/s]. Outputs
    ``state`` and ``end_effector`` (x, y) [m].
    """

    link_lengths: tuple[float, ...] = (1.0, 0.8)
    velocity_limit: float = np.inf

    def __post_init__(self):
        lengths = check_vector("link_lengths", self.link_lengths)
        if lengths.size == 0:
            raise ValueError("link_lengths must hold at least one length; found none")
        for i, length in enumerate(lengths):
            check_positive(f"link_lengths[{i}]", float(length))
        object.__setattr__(self, "link_lengths", tuple(float(v) for v in lengths))
        check_positive("velocity_limit", self.velocity_limit, allow_inf=True)

    @property
    def num_links(self) -> int:
        return len(self.link_lengths)

    @property
    def state_names(self):
        return tuple(f"q{i + 1}" for i in range(self.num_links))

    @property
    def input_names(self):
        return tuple(f"q{i + 1}_dot" for i in range(self.num_links))

    def joint_positions(self, q):
        """Base, elbows and tip: shape ``(..., n + 1, 2)`` [m]."""
        q = check_batch("q", q, self.num_links)
        angles = np.cumsum(q, axis=-1)
        steps = np.stack(
            [self.link_lengths * np.cos(angles), self.link_lengths * np.sin(angles)], axis=-1
        )
        zero = np.zeros((*steps.shape[:-2], 1, 2))
        return np.concatenate([zero, np.cumsum(steps, axis=-2)], axis=-2)

    def forward_kinematics(self, q):
        """End-effector position ``(..., 2)`` [m]."""
        return self.joint_positions(q)[..., -1, :]

    def jacobian(self, q):
        r"""Position Jacobian :math:`\partial p_{tip}/\partial q`, shape ``(..., 2, n)``."""
        points = self.joint_positions(q)
        lever = points[..., -1:, :] - points[..., :-1, :]  # joint i -> tip
        return np.stack([-lever[..., 1], lever[..., 0]], axis=-2)

    @property
    def reach(self) -> tuple[float, float]:
        """Workspace annulus ``(r_min, r_max)`` [m] with unlimited joints."""
        total = sum(self.link_lengths)
        return max(0.0, 2.0 * max(self.link_lengths) - total), total

    def inverse_kinematics(self, target) -> np.ndarray:
        r"""Both 2-link solutions for a tip position, shape ``(2, 2)``.

        Row 0 is elbow-down (``q_2 ≥ 0``), row 1 elbow-up (``q_2 ≤ 0``):

        .. math::

            \cos q_2 = \frac{x^2 + y^2 - l_1^2 - l_2^2}{2 l_1 l_2},\quad
            q_1 = \operatorname{atan2}(y, x) - \operatorname{atan2}(l_2\sin q_2,
                                                               l_1 + l_2\cos q_2)

        Raises :class:`UnreachableError` (a ``ValueError``) outside the annulus.
        """
        if self.num_links != 2:
            raise ValueError(f"analytic inverse kinematics needs 2 links; found {self.num_links}")
        x, y = check_vector("target", target, 2)
        l1, l2 = self.link_lengths
        r = np.hypot(x, y)
        r_min, r_max = self.reach
        tol = 1e-12 * r_max
        if not (r_min - tol <= r <= r_max + tol):
            raise UnreachableError(
                f"target ({x:.4g}, {y:.4g}) at distance {r:.4g} m is unreachable; "
                f"expected a distance in [{r_min:.4g}, {r_max:.4g}] m"
            )
        c2 = np.clip((r**2 - l1**2 - l2**2) / (2 * l1 * l2), -1.0, 1.0)
        solutions = []
        for q2 in (np.arccos(c2), -np.arccos(c2)):
            q1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
            solutions.append([np.arctan2(np.sin(q1), np.cos(q1)), q2])
        return np.array(solutions)

    def dynamics(self, x, u):
        if np.isinf(self.velocity_limit):
            return u + 0.0 * x
        return clip(u, -self.velocity_limit, self.velocity_limit) + 0.0 * x

    def outputs(self):
        return (
            *super().outputs(),
            OutputSpec("end_effector", 2, lambda x, u: self.forward_kinematics(x)),
        )


def planar_arm_urdf(arm: PlanarArm, tip_masses) -> str:
    """URDF of ``arm`` in the x-y plane: joints about +z, a point mass at each link tip."""
    masses = check_vector("tip_masses", tip_masses, arm.num_links)
    links = ['<link name="base"/>']
    joints = []
    parent, offset = "base", 0.0
    for i, (length, mass) in enumerate(zip(arm.link_lengths, masses, strict=True)):
        check_positive(f"tip_masses[{i}]", float(mass))
        name = f"link{i + 1}"
        links.append(
            f'<link name="{name}"><inertial><origin xyz="{length} 0 0"/><mass value="{mass}"/>'
            '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>'
        )
        joints.append(
            f'<joint name="q{i + 1}" type="continuous"><parent link="{parent}"/>'
            f'<child link="{name}"/><origin xyz="{offset} 0 0"/><axis xyz="0 0 1"/></joint>'
        )
        parent, offset = name, length
    links.append('<link name="tip"/>')
    joints.append(
        f'<joint name="tip_weld" type="fixed"><parent link="{parent}"/><child link="tip"/>'
        f'<origin xyz="{offset} 0 0"/></joint>'
    )
    body = "".join(links + joints)
    return f'<?xml version="1.0"?><robot name="planar_arm">{body}</robot>'


def MakePlanarArmMultibody(
    arm: PlanarArm, *, tip_masses=None, gravity: float = 9.81
) -> MultibodyPlant:
    """The dynamic arm as a finalised continuous ``MultibodyPlant``.

    Gravity acts along −y [m/s²]; the base is welded to the world. Ports are
    Drake's: ``actuation`` (joint torques [N·m]) and ``state`` (q, q̇). Tip
    masses default to 1 kg per link.
    """
    masses = np.ones(arm.num_links) if tip_masses is None else tip_masses
    plant = MultibodyPlant(time_step=0.0)
    Parser(plant).AddModelsFromString(planar_arm_urdf(arm, masses), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"))
    g = check_positive("gravity", gravity, allow_zero=True)
    plant.mutable_gravity_field().set_gravity_vector([0.0, -g, 0.0])
    for i in range(arm.num_links):
        joint = plant.GetJointByName(f"q{i + 1}")
        plant.AddJointActuator(f"tau{i + 1}", joint)
    plant.Finalize()
    return plant
