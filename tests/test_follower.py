"""The boundary follower's reference to the wall it follows (rover_iba/planners/boundary.py) and
IBA's side on a re-meet (rover_iba/planners/iba.py)."""

from __future__ import annotations

import math

import numpy as np

from rover_iba.config import RoverConfig
from rover_iba.planners.base import PlannerParams
from rover_iba.planners.boundary import BoundaryFollower, RangeView
from rover_iba.planners.iba import IntelligentBug
from rover_iba.sensing import RangeSimulator
from rover_iba.types import Observation, Point2D, Pose2D, RangeScan, wrap_angle
from rover_iba.world import PolygonObstacle, World

N = 72
BEARINGS = np.arange(N) * (math.tau / N)


def _scan(pose: Pose2D, post: tuple[float, float] | None) -> RangeScan:
    """A 72-beam lidar that sees a post (a point) or nothing."""
    r = np.full(N, math.inf)
    if post is not None:
        dx, dy = post[0] - pose.x_m, post[1] - pose.y_m
        rel = wrap_angle(math.atan2(dy, dx) - pose.yaw_rad)
        r[round(rel / (math.tau / N)) % N] = math.hypot(dx, dy)
    return RangeScan.from_sequences(BEARINGS, np.full(N, math.radians(5.0)), r, np.full(N, 0.1), np.full(N, 12.0))


def _heading(view: RangeView, follower: BoundaryFollower, pose: Pose2D, post: tuple[float, float] | None,
             t: float) -> float:
    view.update(Observation(t, pose, _scan(pose, post)))
    h = follower.heading(view)
    assert h is not None
    return h


def test_a_wall_that_drops_out_of_view_is_circled_from_where_it_was_not_driven_away_from() -> None:
    """Seen once on the right, then gone from the scan (a held reading that was never there, a
    corner left behind): the follower heads for the wall's last place from wherever the rover
    is, so the reference turns as the rover moves. A bearing kept as a direction (the old rule)
    sent the rover on along it for 25 m, away from the block (paper, 8 sectors)."""
    params = PlannerParams()
    view = RangeView(params, hold=False)
    follower = BoundaryFollower(params)
    post = (0.0, 0.8)                      # east of the rover
    follower.start(-1, math.pi / 2)        # obstacle kept on the right
    first = _heading(view, follower, Pose2D(0.0, 0.0, 0.0), post, 0.0)
    assert abs(wrap_angle(first)) < math.radians(60.0)        # along the post, north-ish
    assert follower.wall_point is not None
    assert math.hypot(follower.wall_point[0] - post[0], follower.wall_point[1] - post[1]) < 0.1
    headings = []
    for x in (1.0, 2.0, 3.0):              # driven on north, the post no longer seen
        here = Pose2D(x, 0.0, 0.0)
        h = _heading(view, follower, here, None, x)
        toward = math.atan2(post[1] - here.y_m, post[0] - here.x_m)
        assert abs(wrap_angle(h - toward)) < math.radians(10.0), (x, math.degrees(h), math.degrees(toward))
        headings.append(h)
    # from farther north the post's place lies farther behind: the heading turns with it
    assert wrap_angle(headings[2] - headings[0]) > math.radians(20.0)


def _facing_a_wall(config: RoverConfig) -> tuple[IntelligentBug, Observation]:
    """An IBA planner one step in, 1.3 m from a wall across its way to the goal (longer on the
    west side, so the fresh choice is one side and the test can keep the other)."""
    params = PlannerParams()
    planner = IntelligentBug(params)
    start = Pose2D(0.0, 0.0, 0.0)
    planner.reset(start, Point2D(10.0, 0.0))
    wall = World(name="wall", start=start, goal=Point2D(10.0, 0.0),
                 obstacles=(PolygonObstacle(((1.3, -3.0), (1.6, -3.0), (1.6, 1.0), (1.3, 1.0))),))
    obs = Observation(0.0, start, RangeSimulator(config.sensors).scan(wall.solids, start, np.random.default_rng(0)))
    planner.step(obs)
    return planner, obs


def test_met_again_right_after_a_leave_the_same_side_is_kept(lidar_config: RoverConfig) -> None:
    planner, obs = _facing_a_wall(lidar_config)
    fresh = planner.choose_side(obs, 10.0)
    planner.follower.start(-fresh, 0.0)
    planner.on_leave(obs.pose.point, "free path toward the goal")
    assert planner.choose_side(obs, 10.0) == -fresh       # the leave's side, not a fresh choice
    planner.travel_m += 2.0                                 # past REMEET_M since the leave
    assert planner.choose_side(obs, 10.0) == fresh
