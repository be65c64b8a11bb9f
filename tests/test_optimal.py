"""The shortest-path reference: closed-form cases, gaps, the suite's flags and a grid cross-check."""

from __future__ import annotations

import itertools
import math
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from rover_iba.bench.generate import generate_world
from rover_iba.bench.optimal import (
    _solve,
    is_reachable,
    segments_clearance,
    shortest_path,
)
from rover_iba.geometry import points_clearance
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import CircleObstacle, PolygonObstacle, World, load_world

R = 0.3
WORLDS_DIR = Path(__file__).resolve().parent.parent / "configs" / "worlds"
SUITE_FILES = sorted(WORLDS_DIR.glob("*.toml"))


def _box(x0: float, x1: float, y0: float, y1: float) -> PolygonObstacle:
    return PolygonObstacle(((x0, y0), (x1, y0), (x1, y1), (x0, y1)))


def _world(goal: tuple[float, float], *obstacles: PolygonObstacle | CircleObstacle,
           start: tuple[float, float] = (0.0, 0.0),
           boundary: tuple[tuple[float, float], ...] | None = None) -> World:
    return World("t", Pose2D(start[0], start[1], 0.0), Point2D(*goal), tuple(obstacles), boundary)


def _assert_valid_path(world: World, radius: float,
                       result: tuple[float, list[tuple[float, float]]] | None) -> float:
    assert result is not None
    length, points = result
    assert points[0] == (world.start.x_m, world.start.y_m)
    assert points[-1] == (world.goal.x_m, world.goal.y_m)
    total = 0.0
    for p, q in itertools.pairwise(points):
        assert world.solids.segment_clearance(np.array(p), np.array(q)) >= radius - 1e-9
        total += math.dist(p, q)
    assert length == pytest.approx(total, rel=1e-12)
    assert length >= world.straight_line_m - 1e-9
    return length


# ------------------------------------------------------------------ closed forms

@pytest.mark.parametrize("boundary", [None, ((-5.0, -5.0), (35.0, -5.0), (35.0, 5.0), (-5.0, 5.0))])
def test_empty_world_is_the_straight_line(boundary: tuple[tuple[float, float], ...] | None) -> None:
    world = _world((30.0, 0.0), boundary=boundary)
    result = shortest_path(world, R)
    assert result == (30.0, [(0.0, 0.0), (30.0, 0.0)])


def test_square_block_detour_matches_tangent_plus_arc() -> None:
    # Block x in [a, a+s], |y| <= h; the disc passes one long side: tangent, quarter-ish arc,
    # the side, the mirror arc and tangent.
    a, s, h = 10.0, 4.0, 2.0
    world = _world((2 * a + s, 0.0), _box(a, a + s, -h, h))
    d = math.hypot(a, h)
    heading = math.atan2(h, a) + math.asin(R / d)      # of the tangent from the start
    exact = 2.0 * (math.sqrt(d * d - R * R) + R * heading) + s
    length = _assert_valid_path(world, R, shortest_path(world, R))
    assert exact - 1e-9 <= length <= exact * 1.001
    assert length == pytest.approx(exact, rel=0.01)


def test_circle_detour_matches_tangent_plus_arc() -> None:
    a, r = 10.0, 3.0
    world = _world((2 * a, 0.0), CircleObstacle(a, 0.0, r))
    rho = r + R
    exact = 2.0 * math.sqrt(a * a - rho * rho) + 2.0 * rho * math.asin(rho / a)
    length = _assert_valid_path(world, R, shortest_path(world, R))
    assert exact - 1e-9 <= length <= exact * 1.001


def test_reflex_boundary_corner_matches_tangent_plus_arc() -> None:
    # An L-shaped yard: the only bend is round the boundary's reflex vertex c = (16, 4).
    boundary = ((0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (16.0, 20.0), (16.0, 4.0), (0.0, 4.0))
    world = _world((18.0, 18.0), start=(2.0, 2.0), boundary=boundary)
    c = np.array([16.0, 4.0])
    to_c = c - np.array([2.0, 2.0])
    from_c = np.array([18.0, 18.0]) - c
    d1, d2 = float(np.hypot(*to_c)), float(np.hypot(*from_c))
    # The corner is on the left of the path (a counter-clockwise bend in x, y).
    h1 = math.atan2(to_c[1], to_c[0]) - math.asin(R / d1)
    h2 = math.atan2(from_c[1], from_c[0]) + math.asin(R / d2)
    exact = math.sqrt(d1 * d1 - R * R) + math.sqrt(d2 * d2 - R * R) + R * (h2 - h1)
    length = _assert_valid_path(world, R, shortest_path(world, R))
    assert exact - 1e-9 <= length <= exact * 1.001


def test_result_overestimates_by_at_most_a_millimetre_per_radian() -> None:
    # Off-centre big circle: the bound of the module docstring, L <= L* + 1 mm x turning.
    centre, rho, goal = np.array([15.0, 0.5]), 6.0 + R, np.array([30.0, 0.0])
    world = _world((30.0, 0.0), CircleObstacle(15.0, 0.5, 6.0))
    length = _assert_valid_path(world, R, shortest_path(world, R))
    d1, d2 = float(np.hypot(*centre)), float(np.hypot(*(goal - centre)))
    b1 = math.atan2(centre[1], centre[0])
    b2 = math.atan2(goal[1] - centre[1], goal[0] - centre[0])
    candidates = []
    for side in (1.0, -1.0):  # circle on the right, on the left of the path
        turning = abs((b2 - side * math.asin(rho / d2)) - (b1 + side * math.asin(rho / d1)))
        exact = math.sqrt(d1 * d1 - rho * rho) + math.sqrt(d2 * d2 - rho * rho) + rho * turning
        candidates.append((exact, turning))
    exact, turning = min(candidates)
    assert exact - 1e-9 <= length <= exact + 1e-3 * turning + 1e-6


# ------------------------------------------------------------------ gaps and enclosures

def _wall_with_gap(gap_m: float) -> World:
    boundary = ((-10.0, -10.0), (20.0, -10.0), (20.0, 10.0), (-10.0, 10.0))
    centre = 4.0  # off the straight line, so the path must bend into it
    return _world((10.0, 0.0), _box(5.0, 5.3, -10.0, centre - gap_m / 2),
                  _box(5.0, 5.3, centre + gap_m / 2, 10.0), boundary=boundary)


@pytest.mark.parametrize("gap_m", [0.2, 0.5, 0.59, 2 * R - 0.005])
def test_gap_narrower_than_robot_is_closed(gap_m: float) -> None:
    world = _wall_with_gap(gap_m)
    assert shortest_path(world, R) is None
    assert not is_reachable(world, R)
    assert is_reachable(world, 0.95 * gap_m / 2)  # a thinner robot fits


@pytest.mark.parametrize("gap_m", [2 * R + 0.01, 0.65, 1.0, 2.5])
def test_gap_wider_than_robot_is_open(gap_m: float) -> None:
    world = _wall_with_gap(gap_m)
    result = shortest_path(world, R)
    length = _assert_valid_path(world, R, result)
    assert result is not None
    # The path crosses the wall inside the gap.
    crossings = [(p, q) for p, q in itertools.pairwise(result[1])
                 if (p[0] - 5.15) * (q[0] - 5.15) <= 0]
    assert crossings
    # It hugs the gap's near edge: over (5, y) and (5.3, y) with y = edge + R, which cuts the
    # corner arcs a little, so is a lower bound.
    y = 4.0 - gap_m / 2 + R
    via_edge = math.hypot(5.0, y) + 0.3 + math.hypot(4.7, y)
    assert via_edge <= length <= via_edge * 1.01


def test_start_or_goal_too_close_to_a_solid() -> None:
    world = _world((20.0, 0.0), _box(0.5, 1.0, -1.0, 1.0))  # 0.5 m ahead of the start
    assert shortest_path(world, 0.3) is not None
    assert shortest_path(world, 0.6) is None
    world = _world((20.0, 0.0), CircleObstacle(20.0, 0.45, 0.2))
    assert shortest_path(world, 0.3) is None


def test_negative_radius_is_rejected() -> None:
    with pytest.raises(ValueError):
        shortest_path(_world((5.0, 0.0)), -0.1)


@pytest.mark.parametrize("name", ["goal-enclosed", "start-enclosed", "door-too-narrow"])
def test_enclosed_suite_worlds_have_no_path(name: str) -> None:
    world = load_world(WORLDS_DIR / f"{name}.toml")
    assert shortest_path(world, R) is None
    assert world.reachable is False


def test_narrow_doorway_depends_on_radius() -> None:
    world = load_world(WORLDS_DIR / "narrow-doorway.toml")
    assert is_reachable(world, 0.3)
    assert is_reachable(world, 0.45)
    assert not is_reachable(world, 0.55)


# ------------------------------------------------------------------ the suite

@pytest.mark.parametrize("path", SUITE_FILES, ids=[p.stem for p in SUITE_FILES])
def test_suite_reachable_flags_agree(path: Path) -> None:
    world = load_world(path)
    result = shortest_path(world, R)
    assert world.reachable is (result is not None)
    if result is not None:
        _assert_valid_path(world, R, result)


def test_paper_and_mirror_have_equal_optimal_length() -> None:
    a = shortest_path(load_world(WORLDS_DIR / "paper.toml"), R)
    b = shortest_path(load_world(WORLDS_DIR / "paper-mirrored.toml"), R)
    assert a is not None and b is not None
    assert a[0] == pytest.approx(b[0], abs=1e-9)
    assert a[0] > 52.4 + 1.0


# ------------------------------------------------------------------ the machinery

def test_batched_clearances_match_solids() -> None:
    world = load_world(WORLDS_DIR / "clutter.toml")
    rng = np.random.default_rng(5)
    p = rng.uniform([-6.0, -16.0], [46.0, 16.0], (400, 2))
    q = p + rng.normal(0.0, 6.0, (400, 2))
    batched = segments_clearance(world.solids, p, q)
    single = np.array([world.solids.segment_clearance(a, b) for a, b in zip(p, q, strict=True)])
    np.testing.assert_allclose(batched, single, atol=1e-12)
    pts = points_clearance(world.solids, p)
    np.testing.assert_allclose(pts, [world.solids.clearance(x, y) for x, y in p], atol=1e-12)


@pytest.mark.parametrize("world", [
    load_world(WORLDS_DIR / "rooms.toml"), load_world(WORLDS_DIR / "comb.toml"),
    load_world(WORLDS_DIR / "spiral.toml"), generate_world(3, 0),
], ids=["rooms", "comb", "spiral", "gen-3-0"])
def test_tangent_pruning_loses_nothing(world: World) -> None:
    pruned = shortest_path(world, R)
    full = _solve(world, R, tangents_only=False)
    assert (pruned is None) == (full is None)
    if pruned is not None and full is not None:
        assert pruned[0] == pytest.approx(full[0], abs=1e-9)


def _grid_reachable(world: World, radius: float, spacing: float) -> bool:
    """8-connected flood fill over grid points with clearance >= radius + spacing / sqrt 2.

    Any segment between neighbouring points then stays radius clear, so True means reachable;
    and a path with clearance radius + spacing * sqrt 2 always shows up on the grid.
    """
    x0, x1, y0, y1 = world.bounds()
    xs = np.arange(x0, x1 + spacing, spacing)
    ys = np.arange(y0, y1 + spacing, spacing)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    clear = np.concatenate([points_clearance(world.solids, pts[i:i + 8192])
                            for i in range(0, len(pts), 8192)])
    free = (clear >= radius + spacing / math.sqrt(2.0)).reshape(gx.shape)

    def cell(x: float, y: float) -> tuple[int, int]:
        return round((x - xs[0]) / spacing), round((y - ys[0]) / spacing)

    start, goal = cell(world.start.x_m, world.start.y_m), cell(world.goal.x_m, world.goal.y_m)
    if not (free[start] and free[goal]):
        return False
    seen = np.zeros_like(free)
    seen[start] = True
    todo = deque([start])
    nx, ny = free.shape
    while todo:
        i, j = todo.popleft()
        if (i, j) == goal:
            return True
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if 0 <= a < nx and 0 <= b < ny and free[a, b] and not seen[a, b]:
                    seen[a, b] = True
                    todo.append((a, b))
    return False


@pytest.mark.parametrize("name", ["narrow-doorway", "door-too-narrow", "rooms", "goal-enclosed",
                                  "slalom"])
def test_grid_flood_fill_agrees(name: str) -> None:
    # Every suite world keeps its answer for a robot 0.1 m larger, so a 7 cm grid must agree.
    world = load_world(WORLDS_DIR / f"{name}.toml")
    assert is_reachable(world, R) == is_reachable(world, R + 0.1)
    assert _grid_reachable(world, R + 1e-3, 0.07) == is_reachable(world, R)


def test_grid_flood_fill_agrees_on_generated_worlds() -> None:
    """The generator's margin makes a 7 cm grid flood fill an exact check of the flag."""
    found: dict[bool, World] = {}
    for i in range(60):
        world = generate_world(1, i)
        assert world.reachable is not None
        found.setdefault(world.reachable, world)
        if len(found) == 2:
            break
    assert set(found) == {True, False}
    for flag, world in found.items():
        assert _grid_reachable(world, R + 1e-3, 0.07) is flag, world.name
