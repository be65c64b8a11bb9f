"""Parameter sweeps: ``--param NAME=V1,V2,...`` grids over the planners' shared parameters.

A name is a field of :class:`rover_iba.planners.base.PlannerParams`; its values are parsed as
that field's type (int or float) and checked: finite, never negative, and positive where zero
means nothing (a radius, a speed, a step). Several ``--param`` options make the Cartesian
product, the options varying slowest first, so a grid is listed in the order it was asked for.
An empty grid is the one point "defaults" (``{}``), and a run with no ``--param`` is what it
always was.

A value replaces what :meth:`PlannerParams.from_config` would take from the rover config, for
the planner only: sweeping ``radius_m`` or ``max_speed_mps`` changes what the planner assumes,
not the simulated vehicle, which keeps the config's limits (a way to measure robustness to a
wrong vehicle model).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import fields, replace
from typing import Any

from rover_iba.config import RoverConfig
from rover_iba.errors import ConfigError
from rover_iba.planners.base import PlannerParams

ParamValue = float | int
ParamPoint = dict[str, ParamValue]

# Zero is no answer for these: a size, a speed, a rate, a step or a count.
MUST_BE_POSITIVE: frozenset[str] = frozenset({
    "radius_m", "max_speed_mps", "max_yaw_rate_radps", "max_decel_mps2", "goal_tolerance_m",
    "meet_distance_m", "follow_lookahead_m", "near_range_m", "heading_step_rad",
    "leave_confirm_steps", "loop_radius_m", "yaw_gain_per_s", "carve_history",
})
SOURCE = "--param"


def param_types() -> dict[str, type]:
    """Every sweepable name and its type (taken from the field's default value)."""
    defaults = PlannerParams()
    return {f.name: type(getattr(defaults, f.name)) for f in fields(PlannerParams)}


def _parse_value(name: str, kind: type, text: str) -> ParamValue:
    text = text.strip()
    value: ParamValue
    try:
        value = int(text) if kind is int else float(text)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise ConfigError(SOURCE, name, f"expected {what}, got {text!r}") from None
    if not math.isfinite(value):
        raise ConfigError(SOURCE, name, f"expected a finite number, got {text!r}")
    if name in MUST_BE_POSITIVE and value <= 0:
        raise ConfigError(SOURCE, name, f"expected a value above 0, got {text}")
    if value < 0:
        raise ConfigError(SOURCE, name, f"expected a value of 0 or more, got {text}")
    return value


def parse_param(text: str) -> tuple[str, tuple[ParamValue, ...]]:
    """``NAME=V1,V2,...`` -> (name, values); a ConfigError names what is wrong."""
    name, sep, values_text = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise ConfigError(SOURCE, text, "expected NAME=V1,V2,...")
    types = param_types()
    if name not in types:
        raise ConfigError(SOURCE, name, "unknown planner parameter (expected one of "
                          f"{', '.join(sorted(types))})")
    items = [v for v in values_text.split(",") if v.strip()]
    if not items:
        raise ConfigError(SOURCE, name, "expected at least one value")
    values = tuple(_parse_value(name, types[name], v) for v in items)
    if len(set(values)) != len(values):
        raise ConfigError(SOURCE, name, f"expected each value once, got {values_text}")
    return name, values


def param_grid(options: Sequence[str]) -> list[ParamPoint]:
    """The Cartesian product of every ``--param`` option; ``[{}]`` without any."""
    axes = [parse_param(o) for o in options]
    names = [n for n, _ in axes]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(SOURCE, repeated[0], "given more than once (list all its values in one option)")
    return [dict(zip(names, combo, strict=True))
            for combo in itertools.product(*(values for _, values in axes))]


def planner_params(config: RoverConfig, overrides: Mapping[str, ParamValue]) -> PlannerParams:
    """The parameters a planner runs with: the config's, then the sweep point's."""
    base = PlannerParams.from_config(config.vehicle, config.planner, config.service.offline_lifetime_s)
    values: dict[str, Any] = dict(overrides)  # names and types were checked by parse_param
    return replace(base, **values) if values else base


def format_value(value: ParamValue) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


def point_label(point: Mapping[str, ParamValue]) -> str:
    """``name=value`` pairs in the grid's order, comma-separated; "" for the defaults."""
    return ",".join(f"{k}={format_value(v)}" for k, v in point.items())


def point_slug(point: Mapping[str, ParamValue]) -> str:
    """The label, safe in a file name."""
    return point_label(point).replace(",", "_").replace("=", "-")
