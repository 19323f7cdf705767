"""Sensors: encoders and odometry (noise and delay blocks come with the analysis issue)."""

from systems.sensors.odometry import WheelOdometry, odometry_step

__all__ = ["WheelOdometry", "odometry_step"]
