"""Named, parameterised scenarios: the unit that ``modelfirst run`` executes.

A scenario is a function ``fn(p, session) -> ScenarioResult`` registered with
its description, default parameters (``p`` is a read-only namespace of them,
defaults overridden by ``--set key=value``), default duration and the names of
the metrics it reports.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType, SimpleNamespace
from typing import Any

from modelfirst.diagrams.session import Session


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
    name: str
    description: str
    fn: Callable[[SimpleNamespace, Session], ScenarioResult]
    parameters: Mapping[str, Any]
    metrics: tuple[str, ...]
    duration: float | None = None
    loop: Callable[[SimpleNamespace], Any] | None = None
    kind: str = "run"  # "plan": a planning scenario (also for `modelfirst plan`, reports a path)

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
        params = self.resolve(overrides)
        result = self.fn(SimpleNamespace(**params), session or Session())
        missing = [m for m in self.metrics if m not in result.metrics]
        if missing:
            raise RuntimeError(f"scenario {self.name!r} did not report metrics {missing}")
        return params, result


_REGISTRY: dict[str, Scenario] = {}


def register(
    name: str,
    *,
    description: str,
    metrics,
    duration: float | None = None,
    loop: Callable | None = None,
    kind: str = "run",
    **parameters,
):
    """Decorator registering ``fn(p, session)`` as scenario ``name``.

    ``loop(p)`` (optional) returns the loop that ``modelfirst analyze`` studies:
    an ``modelfirst.analysis.loops.LoopSpec`` or an ``modelfirst.analysis.loops.EstimatorSpec``.
    """

    def decorate(fn):
        if name in _REGISTRY:
            raise ValueError(f"scenario {name!r} is registered twice")
        params = dict(parameters)
        if duration is not None:
            params["duration"] = float(duration)
        _REGISTRY[name] = Scenario(
            name, description, fn, MappingProxyType(params), tuple(metrics), duration, loop, kind
        )
        return fn

    return decorate


def scenarios() -> dict[str, Scenario]:
    """All registered scenarios by name (importing every scenario module)."""
    import modelfirst.diagrams.scenarios  # noqa: F401  (registers on import)

    return dict(sorted(_REGISTRY.items()))


def get_scenario(name: str) -> Scenario:
    table = scenarios()
    if name not in table:
        raise ValueError(f"unknown scenario {name!r}; valid: {', '.join(table)}")
    return table[name]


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
