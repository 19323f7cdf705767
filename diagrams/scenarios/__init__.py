"""Scenario modules; importing this package registers every scenario."""

from diagrams.scenarios import kinematics  # noqa: F401
