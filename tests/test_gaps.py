"""The narrowest gap of a world (rover_iba/bench/gaps.py): the clearance target's condition."""

from __future__ import annotations

import math

import pytest

from rover_iba.bench.gaps import narrowest_gap_m
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import CircleObstacle, Obstacle, PolygonObstacle, World, load_world

from .conftest import WORLDS


def _world(*obstacles: Obstacle, boundary: tuple[tuple[float, float], ...] | None = None) -> World:
    return World(name="t", start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(30.0, 0.0), obstacles=obstacles,
                 boundary=boundary)


def _box(x0: float, y0: float, x1: float, y1: float) -> PolygonObstacle:
    return PolygonObstacle(((x0, y0), (x1, y0), (x1, y1), (x0, y1)))


def test_two_blocks_are_as_far_apart_as_their_facing_sides_and_one_block_has_no_gap() -> None:
    assert narrowest_gap_m(_world(_box(0, 0, 2, 2))) == math.inf          # its faces face through it
    assert narrowest_gap_m(_world(_box(0, 0, 2, 2), _box(3.25, 0.5, 4, 1))) == pytest.approx(1.25)


def test_blocks_that_touch_are_one_solid_and_a_narrower_gap_can_be_passed_over() -> None:
    touching = _world(_box(0, 0, 2, 2), _box(2, 0, 3, 2), _box(5, 0, 6, 2))
    assert narrowest_gap_m(touching) == pytest.approx(2.0)
    wedge = _world(_box(0, 0, 2, 2), _box(2.1, 0, 3, 2), _box(5, 0, 6, 2))
    assert narrowest_gap_m(wedge) == pytest.approx(0.1)
    assert narrowest_gap_m(wedge, at_least_m=0.6) == pytest.approx(2.0)   # the rover never enters 0.1 m


def test_a_u_counts_its_inner_width_and_the_boundary_counts_as_a_solid() -> None:
    u = PolygonObstacle(((0, 0), (4, 0), (4, 3), (3.2, 3), (3.2, 0.5), (0.8, 0.5), (0.8, 3), (0, 3)))
    assert narrowest_gap_m(_world(u)) == pytest.approx(2.4)
    fenced = _world(_box(0, 0, 2, 2), boundary=((-0.9, -5.0), (10.0, -5.0), (10.0, 5.0), (-0.9, 5.0)))
    assert narrowest_gap_m(fenced) == pytest.approx(0.9)


def test_a_circle_is_measured_within_its_circumscribed_polygons_error() -> None:
    gap = narrowest_gap_m(_world(CircleObstacle(0.0, 0.0, 1.0), _box(2.0, -1.0, 3.0, 1.0)))
    assert 1.0 * (1 - 0.006) <= gap <= 1.0


def test_the_public_doors_are_the_gaps_they_are_drawn_with() -> None:
    assert narrowest_gap_m(load_world(WORLDS / "narrow-doorway.toml")) == pytest.approx(1.0)
    assert narrowest_gap_m(load_world(WORLDS / "door-too-narrow.toml")) == pytest.approx(0.5)
    assert narrowest_gap_m(load_world(WORLDS / "rooms.toml")) == pytest.approx(1.4)


def test_a_thin_plate_anywhere_across_a_join_closes_it() -> None:
    """Blocks 3 m apart with a 5 cm plate between them (1.3 m from one, 1.65 m from the other,
    both narrower than asked for): the blocks' 3 m join crosses the plate, so it is no gap; the
    narrowest one left runs from the plate's far corner to the second block's."""
    w = _world(_box(-1, 0, 0, 2), _box(3, 0, 4, 2), _box(1.3, -1, 1.35, 3))
    assert narrowest_gap_m(w, at_least_m=1.7) == pytest.approx(math.hypot(1.65, 1.0))


def test_many_circles_are_measured_a_block_of_pairs_at_a_time() -> None:
    """A forest of 100 posts (3,200 sides, 5.1 M pairs, ten blocks) on a 1.5 m grid."""
    posts = [CircleObstacle(1.5 * (k % 10), 1.5 * (k // 10), 0.25) for k in range(100)]
    gap = narrowest_gap_m(_world(*posts), at_least_m=0.6)
    assert 1.0 * (1 - 0.003) <= gap <= 1.0


def test_parallel_sides_are_joined_across_the_middle_of_their_overlap() -> None:
    """A bare fence 10 m by 4 m: its long sides' closest points tie all along; joined at an end,
    the join would run along a short side and the yard's width be lost."""
    fence = _world(boundary=((0.0, 0.0), (10.0, 0.0), (10.0, 4.0), (0.0, 4.0)))
    assert narrowest_gap_m(fence) == pytest.approx(4.0)
    assert narrowest_gap_m(fence, at_least_m=5.0) == pytest.approx(10.0)
