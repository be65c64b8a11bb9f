"""The boundary follower's reference to the wall it follows (rover_iba/planners/boundary.py) and
IBA's side on a re-meet (rover_iba/planners/iba.py)."""

from __future__ import annotations

import math

import numpy as np

from rover_iba.config import RoverConfig
from rover_iba.planners.base import PlannerParams
from rover_iba.planners.boundary import BoundaryFollower, RangeView, drive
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


def test_a_wall_that_drops_out_of_view_is_gone_round_from_where_it_was() -> None:
    """Seen once on the right, then gone from the scan (a held reading that was never there, a
    corner left behind): the follower goes round the wall's last place at its margin, as round a
    post, neither driving on along the old bearing (it took a paper rover 25 m away from the
    block with the 8 sectors) nor onto the place itself."""
    params = PlannerParams()
    view = RangeView(params, hold=False)
    follower = BoundaryFollower(params)
    post = (0.6, 0.8)                      # ahead on the right
    follower.start(-1, math.atan2(post[1], post[0]))   # obstacle kept on the right
    x, y, yaw, dt = 0.0, 0.0, 0.0, 0.1
    gaps, around, travel = [], 0.0, 0.0
    last = math.atan2(y - post[1], x - post[0])
    for step in range(400):
        pose = Pose2D(x, y, yaw)
        view.update(Observation(step * dt, pose, _scan(pose, post if step == 0 else None)))
        speed, rate = drive(view, params, yaw, follower.heading(view))
        x, y, yaw = x + speed * math.cos(yaw) * dt, y + speed * math.sin(yaw) * dt, yaw + rate * dt
        travel += speed * dt
        gaps.append(math.hypot(x - post[0], y - post[1]))
        now = math.atan2(y - post[1], x - post[0])
        around += wrap_angle(now - last)
        last = now
    assert min(gaps) > params.radius_m, min(gaps)            # never onto the place
    assert max(gaps[100:]) < 2.0, max(gaps[100:])            # and never off along a bearing
    assert travel > 8.0, travel                               # round it, not parked beside it
    assert abs(around) > math.radians(540.0), math.degrees(around)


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


def test_after_a_memory_way_or_by_the_papers_rules_the_side_is_chosen_afresh(lidar_config: RoverConfig) -> None:
    planner, obs = _facing_a_wall(lidar_config)
    fresh = planner.choose_side(obs, 10.0)
    planner.follower.start(-fresh, 0.0)
    planner.on_leave(obs.pose.point, "free path toward the goal")
    assert planner.take_route(obs, "test")                 # the memory's way: no re-meet after it
    assert planner.choose_side(obs, 10.0) == fresh
    paper = IntelligentBug(PlannerParams(), paper_rules=True)
    paper.reset(obs.pose, Point2D(10.0, 0.0))
    paper.step(obs)
    fresh_paper = paper.choose_side(obs, 10.0)
    paper.follower.start(-fresh_paper, 0.0)
    paper.on_leave(obs.pose.point, "free path toward the goal")
    assert paper.choose_side(obs, 10.0) == fresh_paper
