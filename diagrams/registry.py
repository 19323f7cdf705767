"""Named, parameterised scenarios: the unit that ``modelfirst run`` executes.

A scenario is a function ``fn(p, session) -> ScenarioResult`` (``p`` is a read-only
namespace of its parameters: the catalogue's defaults overridden by ``--set
key=value``). Its metadata lives in :mod:`modelfirst.diagrams.catalog`; its module
registers the function with ``@register(name)`` and is imported when the scenario
first runs. This module imports no Drake: the CLI's ``list`` and ``--help`` use it.

:meth:`Scenario.run` adds one metric to every scenario that simulates a plant,
:data:`INPUT_FAULTS` (see there); the catalogue does not list it.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

from modelfirst.diagrams.catalog import SCENARIOS, Entry

if TYPE_CHECKING:
    from modelfirst.systems.simulation import Session


@dataclass
class ScenarioResult:
    """What a scenario returns: metrics (JSON numbers), figures and extra data.

    ``figures`` maps a caption to a matplotlib Figure; ``data`` holds any other
    JSON-serialisable output (a path, a table); ``arrays`` are logs saved as
    ``arrays.npz`` with the report (not printed).
    """

    metrics: dict[str, float]
    figures: dict[str, Any] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    """A catalogued scenario (:class:`~modelfirst.diagrams.catalog.Entry`'s metadata) and,
    imported on first use, the function that runs it and its loop."""

    entry: Entry

    name = property(lambda self: self.entry.name)
    description = property(lambda self: self.entry.description)
    parameters = property(lambda self: self.entry.parameters)
    metrics = property(lambda self: self.entry.metrics)
    kind = property(lambda self: self.entry.kind)
    analyze = property(lambda self: self.entry.analyze)
    has_roa = property(lambda self: self.entry.roa)
    vehicle = property(lambda self: self.entry.vehicle)
    board_options = property(lambda self: self.entry.board_options)

    def _implementation(self) -> tuple[Callable, Callable | None]:
        importlib.import_module(f"{__package__}.scenarios.{self.entry.module}")
        if self.name not in _IMPLEMENTATIONS:
            raise RuntimeError(
                f"module {self.entry.module!r} does not register scenario {self.name!r}"
            )
        return _IMPLEMENTATIONS[self.name]

    @property
    def fn(self) -> Callable[[SimpleNamespace, Session], ScenarioResult]:
        return self._implementation()[0]

    @property
    def loop(self) -> Callable[[SimpleNamespace], Any] | None:
        """``loop(p)`` -> the ``LoopSpec`` / ``EstimatorSpec`` ``modelfirst analyze``
        studies, or None."""
        return self._implementation()[1]

    @property
    def roa(self) -> Callable[[SimpleNamespace], Any] | None:
        """``roa(p)`` -> the ``analysis.roa.RoaSpec`` of ``modelfirst analyze --roa``, or
        None."""
        return self._implementation()[2]

    def resolve(self, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Defaults merged with ``overrides`` (strings are parsed by the default's type)."""
        params = dict(self.parameters)
        for key, value in (overrides or {}).items():
            if key not in params:
                raise ValueError(
                    f"unknown parameter {key!r} for scenario {self.name!r}; "
                    f"valid: {', '.join(sorted(params))}"
                )
            params[key] = parse_value(key, value, params[key])
        return params

    def run(self, overrides=None, *, session: Session | None = None) -> tuple[dict, ScenarioResult]:
        """Run with the defaults merged with ``overrides``; returns ``(parameters,
        result)``, the result's metrics checked against the catalogue and, when the
        scenario simulated plants that all count, with :data:`INPUT_FAULTS` added."""
        from modelfirst.systems.simulation import Session

        params = self.resolve(overrides)
        session = session if session is not None else Session()
        before = session.input_faults.copy()
        result = self.fn(SimpleNamespace(**params), session)
        missing = [m for m in self.metrics if m not in result.metrics]
        if missing:
            raise RuntimeError(f"scenario {self.name!r} did not report metrics {missing}")
        if INPUT_FAULTS in result.metrics:
            raise RuntimeError(
                f"scenario {self.name!r} reports {INPUT_FAULTS!r} itself; the registry adds it"
            )
        faults = session.input_faults.since(before)
        if faults.counted and not faults.uncounted:
            result.metrics[INPUT_FAULTS] = faults.count
        return params, result


INPUT_FAULTS = "input_faults"
"""The metric :meth:`Scenario.run` adds: an int, the number of times a plant replaced a
non-finite input by its safe input, summed over every ``Plant`` the scenario simulated
through its session (inner searches on :meth:`Session.quiet` sessions included; what one
fault is — a plant update, or a simulator step of a continuous plant — is said by the
``Plant``'s docstring). It is present when the scenario simulated at least one plant and
every one of them counted (``Plant(model, count_input_faults=True)``, as
:func:`~modelfirst.systems.simulation.simulate_plant` builds them); absent when no plant
was simulated (planning, kinematics, Monte Carlo in numpy, a hardware session through a
bridge) or when one of the plants could not count (a 0 would claim a check that did not
happen)."""

_SCENARIOS = {entry.name: Scenario(entry) for entry in sorted(SCENARIOS, key=lambda e: e.name)}
_IMPLEMENTATIONS: dict[str, tuple[Callable, Callable | None]] = {}


def register(name: str, *, loop: Callable | None = None, roa: Callable | None = None):
    """Decorator registering ``fn(p, session)`` as the implementation of the catalogued
    scenario ``name`` (:mod:`modelfirst.diagrams.catalog` holds its metadata).

    ``loop(p)`` returns the loop that ``modelfirst analyze`` studies (an
    ``analysis.loops.LoopSpec`` or ``EstimatorSpec``); ``roa(p)`` the ``RoaSpec`` of
    ``analyze --roa``; the catalog's ``analyze`` and ``roa`` flags say whether there are.
    """
    if name not in _SCENARIOS:
        raise ValueError(f"scenario {name!r} is not in the catalog; valid: {', '.join(_SCENARIOS)}")
    if (loop is not None) != _SCENARIOS[name].analyze:
        raise ValueError(f"scenario {name!r}: the catalog's analyze flag and the loop disagree")
    if (roa is not None) != _SCENARIOS[name].has_roa:
        raise ValueError(f"scenario {name!r}: the catalog's roa flag and the roa spec disagree")

    def decorate(fn):
        if name in _IMPLEMENTATIONS:
            raise ValueError(f"scenario {name!r} is registered twice")
        _IMPLEMENTATIONS[name] = (fn, loop, roa)
        return fn

    return decorate


def scenarios() -> dict[str, Scenario]:
    """Every scenario by name (no scenario module is imported)."""
    return dict(_SCENARIOS)


def get_scenario(name: str) -> Scenario:
    if name not in _SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; valid: {', '.join(_SCENARIOS)}")
    return _SCENARIOS[name]


def parse_value(key: str, value: Any, default: Any) -> Any:
    """Convert ``value`` (often a CLI string) to the type of ``default``."""
    if not isinstance(value, str):
        return value
    try:
        if isinstance(default, bool):
            lowered = value.strip().lower()
            if lowered not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError(value)
            return lowered in ("true", "1", "yes")
        if isinstance(default, int):
            return int(value)
        if isinstance(default, float):
            parsed = float(value)
            if math.isnan(parsed):
                raise ValueError(value)
            return parsed
        if isinstance(default, tuple):
            return tuple(float(v) for v in value.split(","))
    except ValueError:
        kind = type(default).__name__
        raise ValueError(
            f"parameter {key!r} expects {kind} (default {default!r}); found {value!r}"
        ) from None
    return value
