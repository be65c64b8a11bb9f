"""What a closed circuit proves (`IntelligentBug.circuit_proof`): the rover's own track can void
it. Also the stall rule's verdict, tried once more per place.

A follower that keeps its distance from walls (45-degree sectors hold it about 1.2 m off, where a
1 m door spans less than a sector) goes round a room past the door it came in by: its circuit is
closed, but the room is not. The rover's track outside the circuit, farther than a follower
keeps from a wall, is the evidence that it is not.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rover_iba.geometry import Solids, point_in_polygon, points_clearance
from rover_iba.planners import iba
from rover_iba.planners.base import PlannerParams
from rover_iba.planners.bug_core import LEFT_TURN
from rover_iba.planners.iba import STUCK_RETRIES, TRACK_CROSSED_M, TRACK_SPACING_M, IntelligentBug
from rover_iba.types import Observation, PlanStatus, Point2D, Pose2D, RangeScan

RADIUS_M = 5.0


def _scan() -> RangeScan:
    return RangeScan.from_sequences([0.0], [0.1], [math.inf], [0.2], [8.0])


def _circled(goal: Point2D, side: int, track: list[tuple[float, float]]) -> tuple[IntelligentBug, Observation]:
    """A memory-less IBA whose loop watch has just closed a circuit round a circle of RADIUS_M
    about the origin, following with ``side``, and whose track is ``track``."""
    bug = IntelligentBug(PlannerParams(), memory=False)
    bug.reset(Pose2D(RADIUS_M, 0.0, -math.pi / 2), goal)
    bug.follower.side = side
    bug.loop.start(Point2D(RADIUS_M, 0.0))
    prev = Point2D(RADIUS_M, 0.0)
    step_m = 0.05
    for k in range(1, 10_000):
        a = -k * step_m / RADIUS_M
        here = Point2D(RADIUS_M * math.cos(a), RADIUS_M * math.sin(a))
        moved = here.distance_to(prev)
        prev = here
        if bug.loop.update(here, a - math.pi / 2, moved):
            break
    else:
        raise AssertionError("no circuit closed")
    bug._track = list(track)
    return bug, Observation(100.0, Pose2D(here.x_m, here.y_m, 0.0), _scan())


def _room_side() -> int:
    """The follower's side for which this circuit is the inside of a room (the goal outside)."""
    for side in (1, -1):
        bug, obs = _circled(Point2D(20.0, 0.0), side, [(0.0, 0.0)])
        proof = bug.circuit_proof(obs)
        if proof is not None:
            assert "encloses the rover" in proof
            return side
    raise AssertionError("neither side makes the circuit a room")


def test_a_room_circuit_with_the_track_inside_is_a_proof_and_not_with_the_track_outside() -> None:
    side = _room_side()
    # anticlockwise seen from above (north, west, south, east), the wall outside: on its right
    assert side == LEFT_TURN
    goal = Point2D(20.0, 0.0)
    inside = [(0.0, 0.0), (2.0, 1.0), (RADIUS_M - 0.5, 0.0)]
    bug, obs = _circled(goal, side, inside)
    assert bug.circuit_proof(obs) is not None
    # a cut corner's worth outside (a follower keeps about that much from a wall): still a proof
    near = [*inside, (RADIUS_M + 0.8 * TRACK_CROSSED_M, 0.0)]
    bug, obs = _circled(goal, side, near)
    assert bug.circuit_proof(obs) is not None
    # it came in from 3 m outside the circuit: through a door the circuit passed by
    came_in = [(0.0, RADIUS_M + 3.0), (0.0, RADIUS_M + 1.0), *inside]
    bug, obs = _circled(goal, side, came_in)
    assert bug.circuit_proof(obs) is None


@pytest.mark.parametrize("where", [(0.0, 0.0), (1.0, -1.0)])
def test_an_island_circuit_round_the_goal_is_void_once_the_track_was_inside_it(where: tuple[float, float]) -> None:
    island_side = -_room_side()
    goal = Point2D(0.5, 0.5)            # inside the circle: circling it as an island encloses the goal
    outside = [(RADIUS_M + 0.4, 0.0), (RADIUS_M + 3.0, 2.0)]
    bug, obs = _circled(goal, island_side, outside)
    proof = bug.circuit_proof(obs)
    assert proof is not None and "encloses the goal" in proof
    bug, obs = _circled(goal, island_side, [*outside, where])
    assert bug.circuit_proof(obs) is None


@pytest.mark.parametrize("memory", [True, False], ids=["iba", "iba-nomem"])
def test_the_track_is_recorded_while_it_drives_and_cleared_by_reset(memory: bool) -> None:
    bug = IntelligentBug(PlannerParams(), memory=memory)
    bug.reset(Pose2D(0.0, 0.0, 0.0), Point2D(50.0, 0.0))
    for k in range(1, 101):   # 10 m north in 0.1 m steps, through the planner's own step
        bug.step(Observation(0.1 * k, Pose2D(0.1 * k, 0.0, 0.0), _scan()))
    xs = [p[0] for p in bug._track]
    assert 19 <= len(xs) <= 21
    assert all(TRACK_SPACING_M - 1e-9 <= b - a < TRACK_SPACING_M + 0.1 + 1e-9 for a, b in itertools.pairwise(xs))
    bug.reset(Pose2D(5.0, 5.0, 0.0), Point2D(50.0, 0.0))
    assert bug._track == [(5.0, 5.0)]


def test_a_full_track_keeps_the_whole_run_more_coarsely(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(iba, "TRACK_MAX", 8)
    bug = IntelligentBug(PlannerParams(), memory=False)
    bug.reset(Pose2D(0.0, 0.0, 0.0), Point2D(50.0, 0.0))
    for k in range(1, 41):
        bug.record_track(Point2D(0.5 * k, 0.0))
    assert len(bug._track) <= 8
    assert bug._track[0] == (0.0, 0.0) and bug._track[-1] == (20.0, 0.0)


def _crossings_inside(x: float, y: float, poly: list[tuple[float, float]]) -> bool:
    """A plain even-odd reference, edge by edge."""
    inside = False
    for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True):
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def test_inside_a_concave_polygon_by_one_point_and_by_many() -> None:
    """The tests track_crossed rests on: points_clearance of the polygon as a solid is negative
    exactly inside it (and point_in_polygon agrees)."""
    poly = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (2.0, 1.0), (0.0, 3.0)]   # a notch from above
    arr = np.array(poly)
    solid = Solids([arr], [])
    known = {(1.0, 1.0): True, (3.0, 0.5): True, (2.0, 0.5): True, (2.0, 2.0): False,
             (2.0, 1.5): False, (5.0, 1.0): False, (-0.5, 0.5): False}
    xy = np.array(list(known))
    assert (points_clearance(solid, xy) < 0.0).tolist() == list(known.values())
    assert [point_in_polygon(x, y, arr) for x, y in known] == list(known.values())
    pts = np.random.default_rng(3).uniform(-1.0, 5.0, size=(400, 2))
    many = points_clearance(solid, pts) < 0.0
    assert many.tolist() == [_crossings_inside(float(x), float(y), poly) for x, y in pts]
    assert 50 < int(many.sum()) < 350


def test_a_place_stuck_at_is_tried_round_the_other_way_once_before_it_ends_the_run() -> None:
    """Five stalls are the follower's history: the first time at a place, IBA turns round with
    the stall count afresh; stuck again near there, the run ends as before. (Memory-less: with
    the memory a known way, when there is one, comes first, as before.)"""
    memory = False
    bug = IntelligentBug(PlannerParams(), memory=memory)
    bug.reset(Pose2D(0.0, 0.0, 0.0), Point2D(50.0, 0.0))
    bug.begin_follow(LEFT_TURN, 0.0, Point2D(0.0, 0.0))
    bug.stalls = 5
    cmd = bug.on_stuck(Observation(10.0, Pose2D(0.0, 0.0, 0.0), _scan()))
    assert cmd.status is PlanStatus.RUNNING and cmd.speed_mps == 0.0
    assert bug.follower.side == -LEFT_TURN and bug.stalls == 0
    bug.stalls = 5
    cmd = bug.on_stuck(Observation(40.0, Pose2D(1.0, 0.5, 0.0), _scan()))   # near the first place
    assert cmd.status is PlanStatus.UNREACHABLE and "after 5 stalls" in cmd.note
    # elsewhere, the same once more, at STUCK_RETRIES places a run at most; reset starts afresh
    bug2 = IntelligentBug(PlannerParams(), memory=memory)
    for _run in range(2):
        bug2.reset(Pose2D(0.0, 0.0, 0.0), Point2D(50.0, 0.0))
        bug2.begin_follow(LEFT_TURN, 0.0, Point2D(0.0, 0.0))
        for k in range(STUCK_RETRIES + 1):
            bug2.stalls = 5
            cmd = bug2.on_stuck(Observation(10.0 * k, Pose2D(10.0 * k, 0.0, 0.0), _scan()))
            assert (cmd.status is PlanStatus.RUNNING) == (k < STUCK_RETRIES), k
    # the paper's IBA keeps the verdict as it was
    paper = IntelligentBug(PlannerParams(), paper_rules=True)
    paper.reset(Pose2D(0.0, 0.0, 0.0), Point2D(50.0, 0.0))
    paper.begin_follow(LEFT_TURN, 0.0, Point2D(0.0, 0.0))
    paper.stalls = 5
    assert paper.on_stuck(Observation(10.0, Pose2D(0.0, 0.0, 0.0), _scan())).status is PlanStatus.UNREACHABLE
