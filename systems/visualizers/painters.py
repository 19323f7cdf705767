"""Meshcat painters: one LeafSystem draws any plant as a set of rods.

Each plant is drawn from a function ``rods(x) -> (k, 2, 3)`` giving the end
points [m] of ``k`` cylinders in the world frame (a mobile base is a flat
disc plus a heading rod, an arm its links, a cart-pole a cart and a pole).
The painter publishes periodically; while the ``Meshcat`` is recording, each
publish adds a frame at the context time, so ``StaticHtml()`` replays it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, Rgba
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from modelfirst.systems.plants.cart_pole import CartPole
from modelfirst.systems.plants.pendulum import Pendulum
from modelfirst.systems.plants.planar_arm import PlanarArm
from modelfirst.systems.validation import check_positive

BLUE = Rgba(0.2, 0.4, 0.8, 1.0)
ORANGE = Rgba(0.95, 0.55, 0.1, 1.0)
GREY = Rgba(0.45, 0.45, 0.45, 1.0)
RED = Rgba(0.8, 0.15, 0.15, 0.8)
GREEN = Rgba(0.1, 0.7, 0.3, 1.0)
PURPLE = Rgba(0.5, 0.2, 0.7, 0.8)
YELLOW = Rgba(0.9, 0.8, 0.1, 1.0)


@dataclass(frozen=True)
class Rod:
    """One drawn cylinder: radius [m] and colour."""

    radius: float
    rgba: Rgba


def _rod_pose(start, end) -> tuple[RigidTransform, float]:
    axis = np.asarray(end, float) - np.asarray(start, float)
    length = float(np.linalg.norm(axis))
    direction = axis / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
    rotation = RotationMatrix.MakeFromOneVector(direction, 2)
    return RigidTransform(rotation, 0.5 * (np.asarray(start) + np.asarray(end))), length


class RodPainter(LeafSystem):
    """Draws a plant in Meshcat from its state.

    .. pydrake_system::

        name: RodPainter
        input_ports:
        - <input_name> (state or pose)

    Parameters
    ----------
    meshcat : pydrake.geometry.Meshcat
    input_name, input_size : str, int
        The port read (``state`` or ``pose``) and its size.
    rods : sequence of Rod
        Appearance of each rod, in the order ``rods_fn`` returns them.
    rods_fn : callable
        ``x -> (k, 2, 3)`` rod end points [m].
    prefix : str
        Meshcat path under which the rods live.
    period : float
        Publish period [s] (also the replay frame period).

    ``ForcedPublish`` also paints (the final frame of a simulation).
    Rod lengths are set with a scale on a unit cylinder, so they can change
    (a telescoping rod is drawn correctly). Non-finite inputs are not drawn
    (the last frame stays), so a faulty state never breaks the replay.
    """

    def __init__(
        self, meshcat: Meshcat, *, input_name, input_size, rods, rods_fn, prefix, period=1 / 32
    ):
        super().__init__()
        if not isinstance(meshcat, Meshcat):
            raise TypeError(f"meshcat must be a pydrake Meshcat; found {type(meshcat).__name__}")
        self._meshcat = meshcat
        self._rods = tuple(rods)
        self._rods_fn = rods_fn
        self._prefix = prefix
        self._input = self.DeclareVectorInputPort(input_name, input_size)
        for i, rod in enumerate(self._rods):
            meshcat.SetObject(f"{prefix}/rod{i}", Cylinder(rod.radius, 1.0), rod.rgba)
        self.DeclarePeriodicPublishEvent(check_positive("period", period), 0.0, self._paint)
        self.DeclareInitializationPublishEvent(self._paint)
        self.DeclareForcedPublishEvent(self._paint)

    def rods(self, x) -> np.ndarray:
        """End points ``(k, 2, 3)`` [m] of the rods drawn for input value ``x``."""
        return np.asarray(self._rods_fn(np.asarray(x, float)), float)

    def _paint(self, context):
        x = self._input.Eval(context)
        if not np.all(np.isfinite(x)):
            return
        for i, (start, end) in enumerate(self.rods(x)):
            pose, length = _rod_pose(start, end)
            path = f"{self._prefix}/rod{i}"
            self._meshcat.SetTransform(path, pose, context.get_time())
            self._meshcat.SetProperty(
                path, "scale", [1.0, 1.0, max(length, 1e-6)], context.get_time()
            )


def _planar(points_xy, z=0.0):
    points_xy = np.asarray(points_xy, float)
    return np.concatenate([points_xy, np.full((*points_xy.shape[:-1], 1), z)], axis=-1)


def MakeMobileBasePainter(meshcat, *, radius=0.1, input_name="pose", input_size=3, prefix="robot"):
    """Top view of a mobile base: a disc of ``radius`` [m] and a heading rod, from ``pose``."""
    check_positive("radius", radius)

    def rods(x):
        centre = np.array([x[0], x[1]])
        heading = centre + radius * np.array([np.cos(x[2]), np.sin(x[2])])
        return np.array(
            [
                [_planar(centre, 0.0), _planar(centre, 0.04)],
                [_planar(centre, 0.05), _planar(heading, 0.05)],
            ]
        )

    return RodPainter(
        meshcat,
        input_name=input_name,
        input_size=input_size,
        rods=(Rod(radius, BLUE), Rod(0.15 * radius, ORANGE)),
        rods_fn=rods,
        prefix=prefix,
    )


def MakeNavigationPainter(meshcat, *, radius=0.15, rollout_points=0, prefix="robot"):
    """A mobile base with what its navigation stack is doing, from one input ``trace`` =
    (x, y, θ [m, m, rad], look-ahead point x, y [m], filter activity in [0, 1], then
    ``rollout_points`` (x, y) [m] of the local planner's chosen rollout): the disc and
    heading rod, a green post at the look-ahead point, a red post above the robot while
    the safety filter changes the command (its height is the activity) and a yellow post
    at each rollout point (the dynamic window's choice)."""
    check_positive("radius", radius)
    count = int(rollout_points)
    if count < 0:
        raise ValueError(f"rollout_points must be >= 0; found {rollout_points}")

    def rods(x):
        centre, carrot = x[:2], x[3:5]
        heading = centre + radius * np.array([np.cos(x[2]), np.sin(x[2])])
        activity = float(np.clip(x[5], 0.0, 1.0))
        posts = [[_planar(p, 0.0), _planar(p, 0.06)] for p in x[6:].reshape(count, 2)]
        return np.array(
            [
                [_planar(centre, 0.0), _planar(centre, 0.04)],
                [_planar(centre, 0.05), _planar(heading, 0.05)],
                [_planar(carrot, 0.0), _planar(carrot, 0.12)],
                [_planar(centre, 0.06), _planar(centre, 0.06 + 0.3 * activity)],
                *posts,
            ]
        )

    return RodPainter(
        meshcat,
        input_name="trace",
        input_size=6 + 2 * count,
        rods=(
            Rod(radius, BLUE),
            Rod(0.15 * radius, ORANGE),
            Rod(0.015, GREEN),
            Rod(0.03, RED),
            *[Rod(0.01, YELLOW)] * count,
        ),
        rods_fn=rods,
        prefix=prefix,
    )


def MakeArmPainter(meshcat, arm: PlanarArm, *, prefix="arm"):
    """Top view of a planar arm from its ``state`` (joint angles)."""
    width = 0.03 * sum(arm.link_lengths)

    def rods(q):
        points = _planar(arm.joint_positions(q))
        return np.stack([points[:-1], points[1:]], axis=1)

    colours = [BLUE if i % 2 == 0 else ORANGE for i in range(arm.num_links)]
    return RodPainter(
        meshcat,
        input_name="state",
        input_size=arm.num_links,
        rods=[Rod(width, c) for c in colours],
        rods_fn=rods,
        prefix=prefix,
    )


def _pole_tip(pivot_x, theta, length):
    """Vertical x-z plane, θ = 0 hanging down."""
    return np.array([pivot_x + length * np.sin(theta), 0.0, -length * np.cos(theta)])


def MakePendulumPainter(meshcat, pendulum: Pendulum, *, prefix="pendulum"):
    """Side view (x-z plane) of a pendulum from its ``state``."""
    l = pendulum.length

    def rods(x):
        tip = _pole_tip(0.0, x[0], l)
        bob = np.array([0.0, 0.04 * l, 0.0])
        return np.array([[np.zeros(3), tip], [tip - bob, tip + bob]])

    return RodPainter(
        meshcat,
        input_name="state",
        input_size=2,
        rods=(Rod(0.02 * l, GREY), Rod(0.08 * l, ORANGE)),
        rods_fn=rods,
        prefix=prefix,
    )


def MakeCartPolePainter(meshcat, cart_pole: CartPole, *, prefix="cartpole"):
    """Side view (x-z plane) of a cart-pole from its ``state``."""
    l = cart_pole.length

    def rods(x):
        pivot = np.array([x[0], 0.0, 0.0])
        half = np.array([0.25 * l, 0.0, 0.0])
        return np.array([[pivot - half, pivot + half], [pivot, _pole_tip(x[0], x[1], l)]])

    return RodPainter(
        meshcat,
        input_name="state",
        input_size=4,
        rods=(Rod(0.12 * l, BLUE), Rod(0.03 * l, ORANGE)),
        rods_fn=rods,
        prefix=prefix,
    )


def paint_path(meshcat: Meshcat, points_xy, *, name="path", rgba=RED, z=0.01):
    """Draw a planar path (``(k, 2)`` points [m]) as a line."""
    points = _planar(np.asarray(points_xy, float), z)
    meshcat.SetLine(name, points.T, 2.0, rgba)


def paint_obstacles(meshcat: Meshcat, circles, *, name="obstacles", height=0.2):
    """Draw circular obstacles ``(k, 3)`` = (x, y, radius) [m] as grey cylinders."""
    for i, (cx, cy, r) in enumerate(np.asarray(circles, float).reshape(-1, 3)):
        path = f"{name}/{i}"
        meshcat.SetObject(path, Cylinder(r, height), GREY)
        meshcat.SetTransform(path, RigidTransform([cx, cy, 0.5 * height]))


def paint_occupancy(
    meshcat: Meshcat, occupied, resolution: float, origin=(0.0, 0.0), *, name="map"
):
    """Draw the occupied cells of a grid (rows = y, columns = x) as flat grey boxes.

    Runs of occupied cells along a row are merged into one box each.
    """
    from pydrake.geometry import Box

    meshcat.Delete(name)
    occupied = np.asarray(occupied, bool)
    count = 0
    for i, row in enumerate(occupied):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], row.astype(int), [0]])))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            width = (stop - start) * resolution
            centre = [
                origin[0] + (start * resolution + width / 2),
                origin[1] + (i + 0.5) * resolution,
                0.01,
            ]
            path = f"{name}/{count}"
            meshcat.SetObject(path, Box(width, resolution, 0.02), GREY)
            meshcat.SetTransform(path, RigidTransform(centre))
            count += 1


def set_top_view(meshcat: Meshcat, xmin, xmax, ymin, ymax):
    """Orthographic camera looking down −z onto the x-y plane."""
    down = RotationMatrix(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]))
    meshcat.Set2dRenderMode(RigidTransform(down, [0.0, 0.0, 10.0]), xmin, xmax, ymin, ymax)
