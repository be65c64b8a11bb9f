"""Bug1's leave after a circuit that proved nothing (`CircuitExit` in rover_iba/planners/iba.py)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from rover_iba.bench.runner import run_episode
from rover_iba.config import RoverConfig
from rover_iba.planners.base import PlannerParams
from rover_iba.planners.boundary import LoopWatch
from rover_iba.planners.iba import EXIT_ARRIVE_M, EXIT_PASSING_M, EXIT_RECEDE_M, CircuitExit
from rover_iba.types import Point2D
from rover_iba.world import load_world

FIXTURES = Path(__file__).parent / "fixtures"


def _lap(loop: LoopWatch, radius_m: float = 2.0, step_m: float = 0.05, jump: tuple[int, int] = (0, 0)
         ) -> tuple[float, Point2D]:
    """Drive the watch anticlockwise (seen from above: x north, y east, yaw from north toward
    east) round a circle from its north point until a circuit closes; the travel it took and
    where the rover stands then. ``jump`` (step, steps): at that step, skip that many steps' arc
    in one (a pose update after a gap: one breadcrumb for a long stretch of travel)."""
    travel, prev = 0.0, Point2D(radius_m, 0.0)
    skipped = 0
    for k in range(1, 10_000):
        if k == jump[0]:
            skipped = jump[1]
        a = -(k + skipped) * step_m / radius_m   # the bearing from the centre, turning anticlockwise
        here = Point2D(radius_m * math.cos(a), radius_m * math.sin(a))
        yaw = a - math.pi / 2                # the tangent, going anticlockwise
        moved = here.distance_to(prev)
        travel, prev = travel + moved, here
        if loop.update(here, yaw, moved):
            return travel, here
    raise AssertionError("no circuit closed")


@pytest.mark.parametrize("jump", [(0, 0), (60, 40)], ids=["even", "a-2m-jump"])
def test_the_exit_is_the_circuit_s_point_nearest_the_goal_reached_the_shorter_way(jump: tuple[int, int]) -> None:
    loop = LoopWatch(PlannerParams())
    loop.start(Point2D(2.0, 0.0))
    travel, here = _lap(loop, jump=jump)
    assert 2 * math.pi * 2.0 * 0.9 < loop.circuit_m < 2 * math.pi * 2.0 * 1.1
    a0 = math.atan2(here.y_m, here.x_m)   # where it stands when the circuit closes
    # goals a quarter turn on (anticlockwise: the bearing falls) or back, and 5 % of the way
    # either side of halfway round (0.6 m of travel on this 12.6 m circle). With the jump (2 m of
    # arc early in the circuit, one crumb for it) a crumb's place in the list is not its share of
    # the travel: the way is judged by travel
    for turns, side in ((0.25, 1), (-0.25, -1), (0.45, 1), (0.55, -1)):
        goal_a = a0 - turns * math.tau
        goal = Point2D(10.0 * math.cos(goal_a), 10.0 * math.sin(goal_a))
        exit_ = CircuitExit.of(loop, here, goal, travel)
        assert exit_ is not None
        nearest = Point2D(2.0 * math.cos(goal_a), 2.0 * math.sin(goal_a))
        # (no crumb inside the jump's arc: the nearest may lie up to half of it away)
        assert exit_.point.distance_to(nearest) < (0.3 if jump[1] == 0 else 1.1), (turns, exit_.point)
        assert exit_.side == side, turns
        assert exit_.until_m == travel + loop.circuit_m


def test_arrival_is_at_the_point_or_passing_it_and_stays_arrived() -> None:
    e = CircuitExit(Point2D(0.0, 0.0), 1, 100.0)
    assert not e.arrived(Point2D(3.0, 0.0))
    assert not e.arrived(Point2D(EXIT_PASSING_M - 0.2, 0.3))   # closer...
    assert e.arrived(Point2D(EXIT_PASSING_M - 0.1, 0.4))       # ...then drawing away, still near
    assert e.arrived(Point2D(5.0, 5.0))                        # and from then on
    f = CircuitExit(Point2D(0.0, 0.0), 1, 100.0)
    assert f.arrived(Point2D(EXIT_ARRIVE_M - 0.01, 0.0))
    g = CircuitExit(Point2D(0.0, 0.0), 1, 100.0)
    assert not g.arrived(Point2D(EXIT_PASSING_M + 0.5, 0.0))
    assert not g.arrived(Point2D(EXIT_PASSING_M + 0.6, 0.0))   # drawing away, but never near
    h = CircuitExit(Point2D(0.0, 0.0), 1, 100.0)
    assert not h.arrived(Point2D(0.8, 0.0))
    assert not h.arrived(Point2D(0.8 + EXIT_RECEDE_M / 2, 0.0))   # a pose's jitter is no pass
    assert not h.arrived(Point2D(0.7, 0.0))
    assert h.arrived(Point2D(0.7 + 1.5 * EXIT_RECEDE_M, 0.0))


def test_a_small_island_beside_the_way_to_a_closed_room_is_left_not_circled(lidar_config: RoverConfig) -> None:
    # a fresh generated world (kept as generated): before the exit rule iba went round a
    # 0.45 x 0.7 m block one way then the other from 212 s until any time limit (checked to 900 s)
    w = load_world(FIXTURES / "walled-goal-small-island.toml")
    r = run_episode(w, "iba", lidar_config, time_limit_s=900.0, record=False)
    # by a proof (the walls seen, or the room's circuit), not by a travel or standstill bound
    proofs = ("close every way", "encloses the rover", "encloses the goal")
    assert r.outcome == "unreachable" and any(p in r.note for p in proofs), (r.outcome, r.note)
