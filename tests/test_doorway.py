"""IBA's leave through a doorway beside the followed wall (rover_iba/planners/doorway.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rover_iba.bench.runner import run_episode
from rover_iba.config import RoverConfig
from rover_iba.planners.base import PlannerParams
from rover_iba.planners.boundary import RangeView
from rover_iba.planners.doorway import DOOR_THROUGH_M, Doorway, find_doorway
from rover_iba.planners.iba import DOOR_REASON, IntelligentBug
from rover_iba.sensing import RangeSimulator
from rover_iba.types import Observation, Point2D, Pose2D
from rover_iba.world import World, world_from_dict

GOAL = Point2D(16.0, 8.0)
START = Point2D(4.0, 0.0)


def _world(door_y: float | None, goal: Point2D = GOAL, start: Point2D = START) -> World:
    """A wall across x = 10 (0.3 m thick), with a 1.4 m doorway from ``door_y`` (or none)."""
    def box(x0: float, x1: float, y0: float, y1: float) -> dict[str, object]:
        return {"kind": "polygon", "points": [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]}
    walls = [box(9.85, 10.15, -12.0, 12.0)] if door_y is None else \
        [box(9.85, 10.15, -12.0, door_y), box(9.85, 10.15, door_y + 1.4, 12.0)]
    return world_from_dict({
        "name": "door", "reachable": True, "start": {"x_m": start.x_m, "y_m": start.y_m, "yaw_deg": 0.0},
        "goal": {"x_m": goal.x_m, "y_m": goal.y_m},
        "boundary": {"points": [[0.0, -12.0], [22.0, -12.0], [22.0, 12.0], [0.0, 12.0]]}, "obstacles": walls})


def _doorways_along_the_wall(w: World, config: RoverConfig, wall_turn: int,
                             best_m: float = math.inf) -> list[tuple[float, Doorway | None, Doorway | None]]:
    """Drive east along the wall 0.8 m short of it, as a follower keeping it on its left would,
    and ask at every step (``wall_turn``: the sign of a turn toward the wall; to the left, -1)."""
    params = PlannerParams()
    view, sim = RangeView(params), RangeSimulator(config.sensors)
    out = []
    for t, y in enumerate(np.arange(-2.0, 8.0, 0.05)):
        pose = Pose2D(9.2, float(y), math.pi / 2)
        view.update(Observation(0.1 * t, pose, sim.scan(w.solids, pose)))
        out.append((float(y), *find_doorway(view, params, pose.point, GOAL, best_m, pose.yaw_rad, wall_turn)))
    return out


def test_a_doorway_beside_the_followed_wall_is_found_and_taken_through_its_middle(
        ardupilot8_config: RoverConfig) -> None:
    found = [(y, any_door) for y, _, any_door in _doorways_along_the_wall(_world(4.0), ardupilot8_config, -1)
             if any_door is not None]
    assert found, "the 1.4 m doorway was never seen"
    for y, door in found:
        # north, through the wall: the far point beyond it, DOOR_THROUGH_M on, and the way there
        # crosses both faces of the wall with the body (0.3 m) inside the doorway
        assert abs(door.heading_rad) < math.radians(40.0) and door.beyond.x_m > 10.15, (y, door)
        assert abs(Point2D(9.2, y).distance_to(door.beyond) - DOOR_THROUGH_M) < 1e-9
        for face_x in (9.85, 10.15):
            cross_y = y + (face_x - 9.2) * math.tan(door.heading_rad)
            assert 4.0 + 0.3 <= cross_y <= 5.4 - 0.3, (y, door, face_x, cross_y)


def test_no_doorway_in_a_solid_wall_nor_away_from_the_wall_and_none_without_the_promise(
        ardupilot8_config: RoverConfig) -> None:
    assert all(d is None and a is None for _, d, a in _doorways_along_the_wall(_world(None), ardupilot8_config, -1))
    # the doorway is to the rover's left: a follower keeping a wall on its right looks the other way
    assert all(a is None for _, _, a in _doorways_along_the_wall(_world(4.0), ardupilot8_config, 1))
    # the promise: the far point must come closer to the goal than the best distance so far
    runs = _doorways_along_the_wall(_world(4.0), ardupilot8_config, -1, best_m=3.0)
    assert all(d is None for _, d, _ in runs) and any(a is not None for _, _, a in runs)


def test_with_the_doorway_leave_iba_goes_through_the_doorway_it_follows_past(
        ardupilot8_config: RoverConfig, monkeypatch: pytest.MonkeyPatch) -> None:
    """Fresh worlds of one wall with a 1.4 m doorway, the goal beyond it, 8 sectors. Without
    the leave (the default) the follower passed the doorway and called the first two goals
    unreachable after 65.3 and 64.6 m (measured 2026-12-25); with it, every goal is reached
    through the doorway, nowhere touched, within 1.5x the straight line."""
    leaves: list[str] = []
    original = IntelligentBug.on_leave

    def on_leave(self: IntelligentBug, here: Point2D, reason: str) -> None:
        leaves.append(reason)
        original(self, here, reason)

    monkeypatch.setattr(IntelligentBug, "on_leave", on_leave)
    for door_y, goal, start in ((4.0, GOAL, START), (-5.0, Point2D(16.0, -2.0), Point2D(4.0, 2.0)),
                                (2.0, Point2D(16.0, 10.0), Point2D(4.0, -3.0))):
        leaves.clear()
        r = run_episode(_world(door_y, goal, start), "iba", ardupilot8_config, record=False,
                        params={"doorway_leave": 1.0})
        assert r.outcome == "reached" and r.min_clearance_m > 0.0, (door_y, r.outcome, r.note)
        assert DOOR_REASON in leaves, (door_y, leaves)
        assert r.path_length_m <= 1.5 * start.distance_to(goal), (door_y, r.path_length_m)
