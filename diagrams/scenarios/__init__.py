"""Scenario modules; importing this package registers every scenario."""

from modelfirst.diagrams.scenarios import control, hardware, kinematics, optimal, planning  # noqa: F401
