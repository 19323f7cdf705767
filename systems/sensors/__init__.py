"""Sensors: encoders and odometry, seeded noise, quantisation."""

from systems.sensors.noise import AddGaussianNoise, Quantizer
from systems.sensors.odometry import WheelOdometry, odometry_step

__all__ = ["AddGaussianNoise", "Quantizer", "WheelOdometry", "odometry_step"]
