"""Meshcat painters: geometry against closed forms, publishing, bad input."""

import numpy as np
import pytest
from pydrake.geometry import Meshcat, MeshcatParams
from pydrake.systems.framework import DiagramBuilder

from modelfirst.systems.plants import CartPole, Pendulum, PlanarArm
from modelfirst.systems.visualizers import (
    MakeArmPainter,
    MakeCartPolePainter,
    MakeMobileBasePainter,
    MakeNavigationPainter,
    MakePendulumPainter,
    paint_obstacles,
    paint_path,
)


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat(MeshcatParams(port=0))  # a port from the OS, not the first free from 7000


def test_pendulum_rod_ends_at_the_bob(meshcat):
    painter = MakePendulumPainter(meshcat, Pendulum(length=0.7))
    theta = 0.9
    rod = painter.rods([theta, 0.0])[0]
    np.testing.assert_allclose(rod[0], [0, 0, 0])
    np.testing.assert_allclose(rod[1], [0.7 * np.sin(theta), 0, -0.7 * np.cos(theta)])
    upright = painter.rods([np.pi, 0.0])[0][1]
    np.testing.assert_allclose(upright, [0, 0, 0.7], atol=1e-15)


def test_cart_pole_pole_starts_on_the_cart(meshcat):
    painter = MakeCartPolePainter(meshcat, CartPole(length=0.5))
    cart, pole = painter.rods([0.3, np.pi, 0.0, 0.0])
    np.testing.assert_allclose(cart.mean(axis=0), [0.3, 0, 0])
    np.testing.assert_allclose(pole, [[0.3, 0, 0], [0.3, 0, 0.5]], atol=1e-15)


def test_arm_rods_follow_forward_kinematics(meshcat):
    arm = PlanarArm(link_lengths=(1.0, 0.5, 0.25))
    q = np.array([0.3, -0.7, 1.1])
    rods = MakeArmPainter(meshcat, arm).rods(q)
    assert rods.shape == (3, 2, 3)
    np.testing.assert_allclose(rods[-1, 1, :2], arm.forward_kinematics(q))
    np.testing.assert_allclose(np.linalg.norm(rods[:, 1] - rods[:, 0], axis=1), arm.link_lengths)


def test_navigation_painter_draws_the_carrot_the_filter_and_the_rollout(meshcat):
    painter = MakeNavigationPainter(meshcat, radius=0.2, rollout_points=2)
    trace = [1.0, 2.0, np.pi / 2, 1.5, 2.5, 1.0, 1.1, 2.1, 1.2, 2.3]
    disc, heading, carrot, active, *rollout = painter.rods(trace)
    np.testing.assert_allclose(disc[:, :2], [[1.0, 2.0]] * 2)
    np.testing.assert_allclose(heading[1, :2], [1.0, 2.2], atol=1e-15)
    np.testing.assert_allclose(carrot[:, :2], [[1.5, 2.5]] * 2)
    assert active[1, 2] - active[0, 2] == pytest.approx(0.3)  # full height when acting
    assert np.linalg.norm(painter.rods([*trace[:5], 0.0, *trace[6:]])[3][1] - active[0]) == 0
    np.testing.assert_allclose([r[0, :2] for r in rollout], [[1.1, 2.1], [1.2, 2.3]])
    assert painter.get_input_port().size() == 10
    with pytest.raises(ValueError, match="rollout_points"):
        MakeNavigationPainter(meshcat, rollout_points=-1)


def test_mobile_base_heading_rod_points_along_theta(meshcat):
    rods = MakeMobileBasePainter(meshcat, radius=0.2).rods([1.0, 2.0, np.pi / 2])
    direction = rods[1, 1] - rods[1, 0]
    np.testing.assert_allclose(direction, [0.0, 0.2, 0.0], atol=1e-15)


def test_painter_publishes_and_survives_non_finite_input(meshcat):
    builder = DiagramBuilder()
    painter = builder.AddSystem(MakePendulumPainter(meshcat, Pendulum(), prefix="test_pendulum"))
    builder.ExportInput(painter.get_input_port(), "state")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    # The packed transform (Drake's testing accessor) changes only on a valid draw.
    before = meshcat._GetPackedTransform("test_pendulum/rod0")
    diagram.get_input_port().FixValue(context, [np.nan, 0.0])
    diagram.ForcedPublish(context)  # not drawn, no exception
    assert meshcat._GetPackedTransform("test_pendulum/rod0") == before
    diagram.get_input_port().FixValue(context, [0.5, 0.0])
    diagram.ForcedPublish(context)
    assert meshcat._GetPackedTransform("test_pendulum/rod0") != before


def test_painter_rejects_a_non_meshcat():
    with pytest.raises(TypeError, match="meshcat must be a pydrake Meshcat; found str"):
        MakePendulumPainter("meshcat", Pendulum())


def test_paths_and_obstacles_are_drawn(meshcat):
    paint_path(meshcat, [[0, 0], [1, 0], [1, 1]], name="test_path")
    paint_obstacles(meshcat, [[0.5, 0.5, 0.1], [1.5, 0.2, 0.3]], name="test_obstacles")
    assert meshcat.HasPath("test_path")
    assert meshcat.HasPath("test_obstacles/0") and meshcat.HasPath("test_obstacles/1")


def test_occupancy_rows_are_merged_into_boxes(meshcat):
    from modelfirst.systems.visualizers import paint_occupancy

    occupied = np.zeros((3, 5), bool)
    occupied[0, 1:4] = True  # one run
    occupied[2, [0, 4]] = True  # two runs
    paint_occupancy(meshcat, occupied, 0.1, name="test_map")
    assert meshcat.HasPath("test_map/2") and not meshcat.HasPath("test_map/3")
