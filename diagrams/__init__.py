"""Scenario builders, the registry and the ``modelfirst`` CLI."""
