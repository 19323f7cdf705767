"""Sensors: encoders and odometry, seeded noise, quantisation."""

from modelfirst.systems.sensors.noise import AddGaussianNoise, Quantizer
from modelfirst.systems.sensors.odometry import WheelOdometry, odometry_step

__all__ = ["AddGaussianNoise", "Quantizer", "WheelOdometry", "odometry_step"]
