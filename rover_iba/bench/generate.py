"""Random "room-and-clutter" worlds for the benchmark and for property tests.

Each world is a rectangular yard of 20-40 m a side, split into rooms by interior walls (thin
rectangles) with doorways 1.0-2.5 m wide — a few walls have no door at all — and strewn with
clutter: axis-aligned boxes, circles and rotated rectangles. Start and goal are random points
at least ``radius_m + 0.3`` m from every solid and at least 10 m apart; the start faces the goal.
The ``reachable`` ground truth is the visibility-graph test of
:mod:`rover_iba.bench.optimal` for a disc of ``radius_m``, computed on the world exactly as it
is written (coordinates are rounded to the millimetre first). Doorless walls and clutter that
blocks a doorway make roughly one world in seven unreachable. A world whose answer would change
if the robot were ``AMBIGUITY_MARGIN_M`` (0.1 m) larger is discarded and drawn again, so that no
ground truth hangs on a gap a hair wider than the robot: a reachable world always leaves at
least 5 cm either side of the body in its tightest passage.

Randomness comes only from ``numpy.random.default_rng``: world ``i`` of seed ``s`` uses the
``i``-th child of ``SeedSequence(s)`` (numpy's documented way to get independent streams), so a
world does not depend on how many others were generated with it, and the files for a seed are
identical byte for byte on every run.
"""

from __future__ import annotations

import argparse
import itertools
import math
import tomllib
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np

from rover_iba.bench.optimal import is_reachable
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import (
    CircleObstacle,
    Obstacle,
    PolygonObstacle,
    World,
    world_from_dict,
    world_to_toml,
)

MIN_SIDE_M = 20.0
MAX_SIDE_M = 40.0
DOOR_MIN_M = 1.0
DOOR_MAX_M = 2.5
START_GOAL_MIN_SEPARATION_M = 10.0
EXTRA_CLEARANCE_M = 0.3          # start/goal clearance beyond the robot radius
MAX_OBSTACLES = 40
AMBIGUITY_MARGIN_M = 0.1        # see the module docstring
_NO_DOOR_PROBABILITY = 0.08
_TWO_DOOR_PROBABILITY = 0.15


def _mm(v: float) -> float:
    return round(float(v), 3)


def _rect(x0: float, x1: float, y0: float, y1: float) -> PolygonObstacle:
    return PolygonObstacle(((_mm(x0), _mm(y0)), (_mm(x1), _mm(y0)),
                            (_mm(x1), _mm(y1)), (_mm(x0), _mm(y1))))


def _rotated_rect(cx: float, cy: float, length: float, width: float,
                  angle: float) -> PolygonObstacle:
    c, s = math.cos(angle), math.sin(angle)
    corners = [(-length / 2, -width / 2), (length / 2, -width / 2),
               (length / 2, width / 2), (-length / 2, width / 2)]
    return PolygonObstacle(tuple((_mm(cx + u * c - v * s), _mm(cy + u * s + v * c))
                                 for u, v in corners))


def _wall_pieces(rng: np.random.Generator, lo: float, hi: float) -> list[tuple[float, float]]:
    """Solid spans of a wall running from lo to hi after cutting its doorways."""
    u = rng.random()
    if u < _NO_DOOR_PROBABILITY:
        n_doors = 0
    elif u < _NO_DOOR_PROBABILITY + _TWO_DOOR_PROBABILITY:
        n_doors = 2
    else:
        n_doors = 1
    doors: list[tuple[float, float]] = []
    for _ in range(n_doors):
        for _attempt in range(20):
            width = float(rng.uniform(DOOR_MIN_M, DOOR_MAX_M))
            a = lo + 1.0
            b = hi - 1.0 - width
            if b <= a:
                break
            start = float(rng.uniform(a, b))
            door = (start, start + width)
            if all(door[1] + 1.0 < d[0] or door[0] > d[1] + 1.0 for d in doors):
                doors.append(door)
                break
    pieces: list[tuple[float, float]] = []
    cursor = lo
    for d0, d1 in sorted(doors):
        pieces.append((cursor, d0))
        cursor = d1
    pieces.append((cursor, hi))
    return pieces


def _walls(rng: np.random.Generator, width_m: float, height_m: float) -> list[Obstacle]:
    """Cross walls at constant x spanning the yard, then maybe one wall per column (constant y)."""
    thickness = float(rng.uniform(0.2, 0.4))
    n_cross = int(rng.integers(0, 3))
    xs: list[float] = []
    for _ in range(50):
        xs = sorted(float(v) for v in rng.uniform(6.0, width_m - 6.0, n_cross))
        if all(b - a >= 6.0 for a, b in itertools.pairwise(xs)):
            break
    else:
        xs = []
    walls: list[Obstacle] = []
    for x in xs:
        for y0, y1 in _wall_pieces(rng, 0.0, height_m):
            walls.append(_rect(x - thickness / 2, x + thickness / 2, y0, y1))
    edges = [0.0, *xs, width_m]
    for x_lo, x_hi in itertools.pairwise(edges):
        if rng.random() < 0.6:
            y = float(rng.uniform(5.0, height_m - 5.0))
            # Reaching into the cross walls' centre lines leaves no sliver at the joints.
            for x0, x1 in _wall_pieces(rng, x_lo, x_hi):
                walls.append(_rect(x0, x1, y - thickness / 2, y + thickness / 2))
    return walls


def _clutter(rng: np.random.Generator, width_m: float, height_m: float,
             count: int) -> list[Obstacle]:
    items: list[Obstacle] = []
    for _ in range(count):
        cx = float(rng.uniform(1.0, width_m - 1.0))
        cy = float(rng.uniform(1.0, height_m - 1.0))
        kind = rng.random()
        if kind < 0.4:
            w, h = rng.uniform(0.4, 2.5, 2)
            items.append(_rect(cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2))
        elif kind < 0.7:
            items.append(CircleObstacle(_mm(cx), _mm(cy), _mm(rng.uniform(0.25, 1.2))))
        else:
            items.append(_rotated_rect(cx, cy, float(rng.uniform(1.0, 4.0)),
                                       float(rng.uniform(0.2, 1.0)),
                                       float(rng.uniform(0.0, math.pi))))
    return items


def _random_world(rng: np.random.Generator, name: str, radius_m: float) -> World | None:
    width_m = round(float(rng.uniform(MIN_SIDE_M, MAX_SIDE_M)), 1)
    height_m = round(float(rng.uniform(MIN_SIDE_M, MAX_SIDE_M)), 1)
    boundary = ((0.0, 0.0), (width_m, 0.0), (width_m, height_m), (0.0, height_m))
    obstacles = _walls(rng, width_m, height_m)
    n_clutter = int(rng.integers(4, 29))
    obstacles += _clutter(rng, width_m, height_m, min(n_clutter, MAX_OBSTACLES - len(obstacles)))
    probe = World(name, Pose2D(0.0, 0.0, 0.0), Point2D(1.0, 1.0), tuple(obstacles), boundary)
    need = radius_m + EXTRA_CLEARANCE_M

    def free_point() -> tuple[float, float] | None:
        for _ in range(100):
            x = _mm(rng.uniform(0.0, width_m))
            y = _mm(rng.uniform(0.0, height_m))
            if probe.solids.clearance(x, y) >= need:
                return x, y
        return None

    for _ in range(50):
        s, g = free_point(), free_point()
        if s is None or g is None:
            return None
        if math.hypot(g[0] - s[0], g[1] - s[1]) >= START_GOAL_MIN_SEPARATION_M:
            break
    else:
        return None
    yaw = math.atan2(g[1] - s[1], g[0] - s[0])
    yaw = math.radians(round(math.degrees(yaw), 3))
    return World(name, Pose2D(s[0], s[1], yaw), Point2D(g[0], g[1]), tuple(obstacles), boundary,
                 description=(f"generated room-and-clutter world ({len(obstacles)} obstacles); "
                              f"reachable is for a disc of radius {radius_m} m"))


def generate_world(seed: int, index: int, radius_m: float = 0.3) -> World:
    """World ``index`` of ``seed``, with ``reachable`` set for a disc of ``radius_m``."""
    if seed < 0 or index < 0:
        raise ValueError("seed and index must be non-negative")
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
    name = f"gen-{seed}-{index}"
    source = f"<generated {name}>"
    while True:
        world = _random_world(rng, name, radius_m)
        if world is None:
            continue
        # Judge reachability on exactly what the file will hold.
        world = world_from_dict(tomllib.loads(world_to_toml(world)), source)
        reachable = is_reachable(world, radius_m)
        if reachable == is_reachable(world, radius_m + AMBIGUITY_MARGIN_M):
            break
    return world_from_dict(tomllib.loads(world_to_toml(replace(world, reachable=reachable))), source)


def iter_generated(count: int, seed: int, out_dir: Path,
                   radius_m: float = 0.3) -> Iterator[tuple[World, Path]]:
    """Generate and write the worlds one by one, yielding each with its file."""
    if count < 0:
        raise ValueError(f"count must be non-negative, got {count}")
    if not radius_m > 0.0 or not math.isfinite(radius_m):
        raise ValueError(f"radius_m must be a positive number, got {radius_m}")
    out_dir.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        world = generate_world(seed, i, radius_m)
        path = out_dir / f"{world.name}.toml"
        path.write_text(world_to_toml(world), encoding="utf-8")
        yield world, path


def generate_worlds(count: int, seed: int, out_dir: Path, radius_m: float = 0.3) -> list[Path]:
    """Write ``gen-<seed>-<i>.toml`` for i in range(count) into out_dir; return the paths."""
    return [path for _, path in iter_generated(count, seed, out_dir, radius_m)]


def main_generate(argv: list[str] | None = None) -> int:
    """``rover-iba-bench generate``: write random worlds, one line per world on stdout."""
    parser = argparse.ArgumentParser(prog="rover-iba-bench generate",
                                     description="Write random room-and-clutter world files.")
    parser.add_argument("--count", type=int, required=True, help="number of worlds")
    parser.add_argument("--seed", type=int, required=True, help="non-negative random seed")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--radius-m", type=float, default=0.3,
                        help="robot radius for the reachable flag (default 0.3)")
    args = parser.parse_args(argv)
    if args.count < 0:
        parser.error("--count must be non-negative")
    if args.seed < 0:
        parser.error("--seed must be non-negative")
    if not args.radius_m > 0.0 or not math.isfinite(args.radius_m):
        parser.error("--radius-m must be a positive number")
    for world, path in iter_generated(args.count, args.seed, args.out, args.radius_m):
        print(f"{world.name}\treachable={'true' if world.reachable else 'false'}\t{path}")
    return 0
