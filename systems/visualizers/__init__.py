"""Meshcat painters for every plant, paths and obstacles."""

from modelfirst.systems.visualizers.painters import (
    MakeArmPainter,
    MakeCartPolePainter,
    MakeMobileBasePainter,
    MakeNavigationPainter,
    MakePendulumPainter,
    Rod,
    RodPainter,
    paint_obstacles,
    paint_occupancy,
    paint_path,
    set_top_view,
)

__all__ = [
    "MakeArmPainter",
    "MakeCartPolePainter",
    "MakeMobileBasePainter",
    "MakeNavigationPainter",
    "MakePendulumPainter",
    "Rod",
    "RodPainter",
    "paint_obstacles",
    "paint_occupancy",
    "paint_path",
    "set_top_view",
]
