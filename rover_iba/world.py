"""World files: the public TOML format for obstacle scenes, loaded and validated.

Format (a public contract; see docs/worlds.md)::

    name = "u-trap"
    description = "..."
    reachable = true                 # optional ground truth
    [home]  lat_deg, lon_deg, alt_m  # optional
    [start] x_m, y_m, yaw_deg        # local NED metres, yaw clockwise from north
    [goal]  x_m, y_m
    [boundary] points = [[x, y], ...]   # optional; outside is solid
    [[obstacles]] kind = "polygon", points = [[x, y], ...]
    [[obstacles]] kind = "circle", center = [x, y], radius_m = r

A bad file raises :class:`WorldError` naming the file, the key and what was expected.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from rover_iba.errors import WorldError
from rover_iba.geometry import Solids, point_in_polygon, polygon_is_simple
from rover_iba.types import FloatArray, Point2D, Pose2D, wrap_angle

DEFAULT_HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL's default location (CMAC)


@dataclass(frozen=True)
class Home:
    lat_deg: float = DEFAULT_HOME[0]
    lon_deg: float = DEFAULT_HOME[1]
    alt_m: float = DEFAULT_HOME[2]


@dataclass(frozen=True)
class PolygonObstacle:
    points: tuple[tuple[float, float], ...]

    def as_array(self) -> FloatArray:
        return np.array(self.points, dtype=np.float64)

    @property
    def perimeter_m(self) -> float:
        p = self.as_array()
        return float(np.sum(np.hypot(*(np.roll(p, -1, axis=0) - p).T)))


@dataclass(frozen=True)
class CircleObstacle:
    center_x_m: float
    center_y_m: float
    radius_m: float

    @property
    def perimeter_m(self) -> float:
        return math.tau * self.radius_m


Obstacle = PolygonObstacle | CircleObstacle


@dataclass(frozen=True)
class World:
    name: str
    start: Pose2D
    goal: Point2D
    obstacles: tuple[Obstacle, ...] = ()
    boundary: tuple[tuple[float, float], ...] | None = None
    description: str = ""
    reachable: bool | None = None
    home: Home = field(default_factory=Home)
    source: str = "<memory>"

    @cached_property
    def solids(self) -> Solids:
        return Solids(
            [o.as_array() for o in self.obstacles if isinstance(o, PolygonObstacle)],
            [(o.center_x_m, o.center_y_m, o.radius_m)
             for o in self.obstacles if isinstance(o, CircleObstacle)],
            None if self.boundary is None else np.array(self.boundary, dtype=np.float64),
        )

    @property
    def straight_line_m(self) -> float:
        return self.start.point.distance_to(self.goal)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of everything in the world."""
        pts: list[tuple[float, float]] = [(self.start.x_m, self.start.y_m),
                                          (self.goal.x_m, self.goal.y_m)]
        if self.boundary:
            pts.extend(self.boundary)
        for o in self.obstacles:
            if isinstance(o, PolygonObstacle):
                pts.extend(o.points)
            else:
                pts.extend([(o.center_x_m - o.radius_m, o.center_y_m - o.radius_m),
                            (o.center_x_m + o.radius_m, o.center_y_m + o.radius_m)])
        xs = [p[0] for p in pts]
        ys = [p[1] for p in pts]
        return min(xs), max(xs), min(ys), max(ys)


# ---------------------------------------------------------------------------- loading

class _Reader:
    """Typed access to a TOML table that raises WorldError naming the key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, expected: str) -> WorldError:
        return WorldError(self.source, key, expected)

    def table(self, data: Mapping[str, Any], key: str, required: bool = True) -> Mapping[str, Any] | None:
        if key not in data:
            if required:
                raise self.fail(key, "missing table")
            return None
        value = data[key]
        if not isinstance(value, Mapping):
            raise self.fail(key, f"expected a table, got {type(value).__name__}")
        return value

    def only_keys(self, data: Mapping[str, Any], path: str, allowed: tuple[str, ...]) -> None:
        extra = sorted(set(data) - set(allowed))
        if extra:
            raise self.fail(f"{path}.{extra[0]}", f"unknown key (expected {', '.join(allowed)})")

    def number(self, data: Mapping[str, Any], key: str, path: str,
               default: float | None = None, positive: bool = False) -> float:
        if key not in data:
            if default is None:
                raise self.fail(path, "missing number")
            return default
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(path, f"expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise self.fail(path, f"expected a finite number, got {value!r}")
        if positive and value <= 0:
            raise self.fail(path, f"expected a positive number, got {value!r}")
        return float(value)

    def point(self, value: Any, path: str) -> tuple[float, float]:
        if (not isinstance(value, list) or len(value) != 2
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
            raise self.fail(path, f"expected [x_m, y_m] (two numbers), got {value!r}")
        if not all(math.isfinite(v) for v in value):
            raise self.fail(path, f"expected finite numbers, got {value!r}")
        return float(value[0]), float(value[1])

    def ring(self, data: Mapping[str, Any], path: str) -> tuple[tuple[float, float], ...]:
        pts = data.get("points")
        if not isinstance(pts, list):
            raise self.fail(f"{path}.points", "missing list of [x_m, y_m] vertices")
        ring = tuple(self.point(p, f"{path}.points[{i}]") for i, p in enumerate(pts))
        if len(ring) >= 4 and ring[0] == ring[-1]:
            ring = ring[:-1]  # tolerate an explicitly closed ring
        if len(ring) < 3:
            raise self.fail(f"{path}.points", f"expected at least 3 vertices, got {len(ring)}")
        if not polygon_is_simple(np.array(ring)):
            raise self.fail(f"{path}.points", "expected a simple polygon (no self-intersection, "
                            "no repeated vertex, non-zero area)")
        return ring


_TOP_KEYS = {"name", "description", "reachable", "home", "start", "goal", "boundary", "obstacles"}


def world_from_dict(data: Mapping[str, Any], source: str = "<memory>") -> World:
    """Validate a parsed world table (the TOML document) into a World."""
    r = _Reader(source)
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise r.fail(unknown[0], f"unknown key (expected one of {', '.join(sorted(_TOP_KEYS))})")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise r.fail("name", "expected a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise r.fail("description", "expected a string")
    reachable = data.get("reachable")
    if reachable is not None and not isinstance(reachable, bool):
        raise r.fail("reachable", "expected true or false")

    home_t = r.table(data, "home", required=False)
    if home_t is not None:
        r.only_keys(home_t, "home", ("lat_deg", "lon_deg", "alt_m"))
    home = Home() if home_t is None else Home(
        r.number(home_t, "lat_deg", "home.lat_deg", DEFAULT_HOME[0]),
        r.number(home_t, "lon_deg", "home.lon_deg", DEFAULT_HOME[1]),
        r.number(home_t, "alt_m", "home.alt_m", DEFAULT_HOME[2]),
    )
    if not -90.0 <= home.lat_deg <= 90.0:
        raise r.fail("home.lat_deg", f"expected -90..90, got {home.lat_deg}")
    if not -180.0 <= home.lon_deg <= 180.0:
        raise r.fail("home.lon_deg", f"expected -180..180, got {home.lon_deg}")

    start_t = r.table(data, "start")
    goal_t = r.table(data, "goal")
    assert start_t is not None and goal_t is not None
    r.only_keys(start_t, "start", ("x_m", "y_m", "yaw_deg"))
    r.only_keys(goal_t, "goal", ("x_m", "y_m"))
    start = Pose2D(r.number(start_t, "x_m", "start.x_m"), r.number(start_t, "y_m", "start.y_m"),
                   wrap_angle(math.radians(r.number(start_t, "yaw_deg", "start.yaw_deg", 0.0))))
    goal = Point2D(r.number(goal_t, "x_m", "goal.x_m"), r.number(goal_t, "y_m", "goal.y_m"))

    boundary_t = r.table(data, "boundary", required=False)
    if boundary_t is not None:
        r.only_keys(boundary_t, "boundary", ("points",))
    boundary = None if boundary_t is None else r.ring(boundary_t, "boundary")

    obstacles: list[Obstacle] = []
    raw = data.get("obstacles", [])
    if not isinstance(raw, list):
        raise r.fail("obstacles", "expected an array of tables ([[obstacles]])")
    for i, ob in enumerate(raw):
        path = f"obstacles[{i}]"
        if not isinstance(ob, Mapping):
            raise r.fail(path, "expected a table")
        kind = ob.get("kind")
        if kind == "polygon":
            extra = sorted(set(ob) - {"kind", "points"})
            if extra:
                raise r.fail(f"{path}.{extra[0]}", "unknown key for a polygon (kind, points)")
            obstacles.append(PolygonObstacle(r.ring(ob, path)))
        elif kind == "circle":
            extra = sorted(set(ob) - {"kind", "center", "radius_m"})
            if extra:
                raise r.fail(f"{path}.{extra[0]}", "unknown key for a circle (kind, center, radius_m)")
            if "center" not in ob:
                raise r.fail(f"{path}.center", "missing [x_m, y_m]")
            cx, cy = r.point(ob["center"], f"{path}.center")
            obstacles.append(CircleObstacle(cx, cy, r.number(ob, "radius_m", f"{path}.radius_m",
                                                             positive=True)))
        else:
            raise r.fail(f"{path}.kind", f'expected "polygon" or "circle", got {kind!r}')

    world = World(name=name, description=description, reachable=reachable, home=home,
                  start=start, goal=goal, obstacles=tuple(obstacles), boundary=boundary,
                  source=source)
    for label, p in (("start", start.point), ("goal", goal)):
        for i, ob in enumerate(obstacles):
            inside = (point_in_polygon(p.x_m, p.y_m, ob.as_array()) if isinstance(ob, PolygonObstacle)
                      else math.hypot(p.x_m - ob.center_x_m, p.y_m - ob.center_y_m) <= ob.radius_m)
            if inside:
                raise r.fail(label, f"({p.x_m}, {p.y_m}) lies inside obstacles[{i}]")
        if boundary is not None and not point_in_polygon(p.x_m, p.y_m, np.array(boundary)):
            raise r.fail(label, f"({p.x_m}, {p.y_m}) lies outside the boundary")
    if start.point.distance_to(goal) < 1e-6:
        raise r.fail("goal", "expected a goal distinct from the start")
    return world


def load_world(path: str | Path) -> World:
    """Read and validate one world file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise WorldError(str(p), "<file>", f"cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise WorldError(str(p), "<file>", "expected UTF-8 text") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise WorldError(str(p), "<toml>", f"not valid TOML: {exc}") from exc
    return world_from_dict(data, str(p))


def load_worlds(directory: str | Path) -> list[World]:
    """Every ``*.toml`` world in a directory, sorted by name; names must be unique."""
    d = Path(directory)
    if not d.is_dir():
        raise WorldError(str(d), "<directory>", "expected a directory of *.toml worlds")
    worlds = [load_world(p) for p in sorted(d.glob("*.toml"))]
    seen: dict[str, str] = {}
    for w in worlds:
        if w.name in seen:
            raise WorldError(w.source, "name", f"duplicate name {w.name!r} (also in {seen[w.name]})")
        seen[w.name] = w.source
    return sorted(worlds, key=lambda w: w.name)


def world_to_toml(world: World) -> str:
    """Serialise a World in the public format (used by the generator)."""
    def num(v: float) -> str:
        return repr(round(v, 6))

    def pts(points: tuple[tuple[float, float], ...]) -> str:
        return "[" + ", ".join(f"[{num(x)}, {num(y)}]" for x, y in points) + "]"

    lines = [f"name = {_toml_str(world.name)}", f"description = {_toml_str(world.description)}"]
    if world.reachable is not None:
        lines.append(f"reachable = {'true' if world.reachable else 'false'}")
    lines += ["", "[home]", f"lat_deg = {num(world.home.lat_deg)}",
              f"lon_deg = {num(world.home.lon_deg)}", f"alt_m = {num(world.home.alt_m)}",
              "", "[start]", f"x_m = {num(world.start.x_m)}", f"y_m = {num(world.start.y_m)}",
              f"yaw_deg = {num(math.degrees(world.start.yaw_rad))}",
              "", "[goal]", f"x_m = {num(world.goal.x_m)}", f"y_m = {num(world.goal.y_m)}"]
    if world.boundary is not None:
        lines += ["", "[boundary]", f"points = {pts(world.boundary)}"]
    for ob in world.obstacles:
        lines += ["", "[[obstacles]]"]
        if isinstance(ob, PolygonObstacle):
            lines += ['kind = "polygon"', f"points = {pts(ob.points)}"]
        else:
            lines += ['kind = "circle"', f"center = [{num(ob.center_x_m)}, {num(ob.center_y_m)}]",
                      f"radius_m = {num(ob.radius_m)}"]
    return "\n".join(lines) + "\n"


def _toml_str(s: str) -> str:
    # TOML basic strings may not hold raw control characters (U+0000-U+001F, U+007F).
    escapes = {"\\": "\\\\", '"': '\\"', "\n": "\\n", "\t": "\\t", "\r": "\\r"}
    return '"' + "".join(escapes.get(c, f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else c)
                         for c in s) + '"'
