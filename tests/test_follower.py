"""The boundary follower's reference to the wall it follows (rover_iba/planners/boundary.py) and
IBA's side on a re-meet (rover_iba/planners/iba.py)."""

from __future__ import annotations

import math

import numpy as np

from rover_iba.config import RoverConfig
from rover_iba.planners.base import PlannerParams
from rover_iba.planners.boundary import (
    PASS_FROM_GOAL_M,
    PASS_SLACK_M,
    PASS_TURN_RAD,
    BoundaryFollower,
    RangeView,
    drive,
    wide_heading,
)
from rover_iba.planners.bug_core import NO_REVERSE_STANDSTILL_S, STALL_RADIUS_M, STANDSTILL_GIVE_UP_S
from rover_iba.planners.distbug import DistBug
from rover_iba.planners.iba import IntelligentBug
from rover_iba.sensing import RangeSimulator
from rover_iba.types import Observation, PlanStatus, Point2D, Pose2D, RangeScan, wrap_angle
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


def test_met_again_after_turning_away_from_the_wall_the_side_is_chosen_afresh(lidar_config: RoverConfig) -> None:
    """A leave that turned away from the followed wall to head for the goal meets another
    obstacle, not that wall's corner: the side is chosen afresh. Within 10 degrees of the
    heading, or on the wall's side, the leave's side is kept."""
    planner, obs = _facing_a_wall(lidar_config)
    fresh = planner.choose_side(obs, 10.0)
    side = -fresh
    planner.follower.start(side, 0.0)      # the wall toward -side of the heading
    for yaw, moved_m, kept in ((-side * 0.5, 1.0, False), (-side * 0.1, 1.0, True), (side * 0.5, 1.0, True),
                               (-side * 0.5, 0.2, True)):
        # yaw -side*0.5: the goal (bearing 0) lies 0.5 rad toward +side, away from the wall;
        # 0.2 m since the leave is nearer than the wall was kept (0.75 m): leave and meet chattering
        planner._yaw = yaw
        planner.on_leave(obs.pose.point, "free path toward the goal")
        planner.travel_m += moved_m
        assert planner.choose_side(obs, 10.0) == (side if kept else fresh), (yaw, moved_m)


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


def test_a_rover_that_never_moves_ends_unreachable_after_the_standstill_bound() -> None:
    """Whatever the planner asks, a rover that stays inside the stall circle (its commands
    stopped downstream, as the setpoint safety stops a boxed-in car) ends the run unreachable
    after its standstill bound, not at the benchmark's time limit; moving on resets the bound; a
    new goal (the service resets the planner) starts it again. (A 20 s bound for the test's time;
    the default is STANDSTILL_GIVE_UP_S, and the paper's planners have none.)"""
    bound_s = 20.0
    empty = RangeScan.from_sequences(BEARINGS, np.full(N, math.radians(5.0)), np.full(N, math.inf),
                                     np.full(N, 0.1), np.full(N, 12.0))

    def planner_for(goal: Point2D) -> IntelligentBug:
        planner = IntelligentBug(PlannerParams())
        assert planner.standstill_s == STANDSTILL_GIVE_UP_S
        planner.standstill_s = bound_s
        planner.reset(Pose2D(0.0, 0.0, 0.0), goal)
        return planner

    planner = planner_for(Point2D(30.0, 0.0))
    t, ended = 0.0, None
    while t < 2.0 * bound_s and ended is None:
        drift = 0.4 * STALL_RADIUS_M * math.sin(t)      # shuffling about inside the circle
        cmd = planner.step(Observation(t, Pose2D(drift, 0.0, 0.0), empty))
        if cmd.status is not PlanStatus.RUNNING:
            ended = (t, cmd)
        t += 0.1
    assert ended is not None
    assert bound_s < ended[0] < bound_s + 0.5
    assert ended[1].status is PlanStatus.UNREACHABLE and "no way out" in ended[1].note
    moving = planner_for(Point2D(300.0, 0.0))
    for i in range(int(2.0 * bound_s / 0.1)):     # 0.1 m a step: never still
        cmd = moving.step(Observation(i * 0.1, Pose2D(0.1 * i, 0.0, 0.0), empty))
        assert cmd.status is PlanStatus.RUNNING, cmd.note
    again = planner_for(Point2D(30.0, 0.0))
    t = 0.0
    for goal in (Point2D(30.0, 0.0), Point2D(0.0, 30.0)):
        again.reset(Pose2D(0.0, 0.0, 0.0), goal)
        for _ in range(int(0.8 * bound_s / 0.1)):
            assert again.step(Observation(t, Pose2D(0.0, 0.0, 0.0), empty)).status is PlanStatus.RUNNING
            t += 0.1
    assert IntelligentBug(PlannerParams(), paper_rules=True).standstill_s == math.inf
    assert DistBug(PlannerParams(), paper_rule=True).standstill_s == math.inf


def test_a_car_that_cannot_reverse_nose_on_to_a_block_says_unreachable_within_its_shorter_bound() -> None:
    """Measured on PX4's SIH rover (docs/px4.md): a car that cannot reverse stopped nose-on to
    paper's block A with 0.4 m to spare, no forward arc free, and stood; PX4 did not hold it still
    (4-10 mm/s of creep). Offline, from that pose: unreachable, never a collision, within
    NO_REVERSE_STANDSTILL_S of standing, not STANDSTILL_GIVE_UP_S; the same car allowed to reverse
    keeps the long bound (it has a way out to try)."""
    from dataclasses import replace

    from rover_iba.bench.runner import run_episode
    from rover_iba.config import load_rover_config
    from rover_iba.world import load_world
    from tests.conftest import CAR_TOML, LIDAR72, WORLDS

    config = load_rover_config(CAR_TOML, LIDAR72)
    no_reverse = replace(config, vehicle=replace(config.vehicle, can_reverse=False, max_reverse_speed_mps=0.0))
    paper = load_world(WORLDS / "paper.toml")
    nose_on = replace(paper, start=Pose2D(12.98, -0.25, math.radians(1.5)))   # block A's face at x = 14
    result = run_episode(nose_on, "iba", no_reverse, record=False)
    assert result.outcome == "unreachable", result.note
    assert "no way out" in result.note and result.min_clearance_m > 0.0
    assert NO_REVERSE_STANDSTILL_S < result.time_s < NO_REVERSE_STANDSTILL_S + 5.0
    assert IntelligentBug(PlannerParams.from_config(no_reverse.vehicle, no_reverse.planner)).standstill_s \
        == NO_REVERSE_STANDSTILL_S
    assert IntelligentBug(PlannerParams.from_config(config.vehicle, config.planner)).standstill_s \
        == STANDSTILL_GIVE_UP_S


def _view_from_origin(config: RoverConfig,
                      *blocks: tuple[float, float, float, float]) -> tuple[RangeView, PlannerParams]:
    """What the config's sensors see from the origin, facing +x, of these (x0, y0, x1, y1) blocks."""
    world = World(name="t", start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(10.0, 0.0), boundary=None,
                  obstacles=tuple(PolygonObstacle(((x0, y0), (x1, y0), (x1, y1), (x0, y1)))
                                  for x0, y0, x1, y1 in blocks))
    params = PlannerParams()
    view = RangeView(params, hold=False)
    pose = Pose2D(0.0, 0.0, 0.0)
    view.update(Observation(0.0, pose, RangeSimulator(config.sensors).scan(world.solids, pose)))
    return view, params


def test_a_line_that_grazes_a_corner_is_turned_to_pass_it_at_the_follow_margin(lidar_config: RoverConfig) -> None:
    """A block's corner 0.6 m beside the line to the goal (a 0.3 m body passes it at 0.3 m): the
    heading turns away, by no more than it takes to pass at the follow margin; within
    PASS_FROM_GOAL_M of the goal (it may lie by the block) and with the corner beyond the length
    asked about, the line stays."""
    view, params = _view_from_origin(lidar_config, (2.0, 0.6, 4.0, 3.0))
    heading = wide_heading(view, params, 0.0, 10.0, 10.0)
    assert -PASS_TURN_RAD <= heading < 0.0, math.degrees(heading)
    ahead = view.nx * math.cos(heading) + view.ny * math.sin(heading) > 0.0
    beside = np.abs(-view.nx * math.sin(heading) + view.ny * math.cos(heading))[ahead & (view.ndist <= 3.0)]
    assert beside.min() >= params.radius_m + params.follow_margin_m - PASS_SLACK_M, beside.min()
    # one heading step less would not pass as wide: the turn is the least that does
    less = heading + params.heading_step_rad
    beside_less = np.abs(-view.nx * math.sin(less) + view.ny * math.cos(less))[
        (view.nx * math.cos(less) + view.ny * math.sin(less) > 0.0) & (view.ndist <= 3.0)]
    assert beside_less.min() < params.radius_m + params.follow_margin_m - PASS_SLACK_M
    assert wide_heading(view, params, 0.0, 10.0, PASS_FROM_GOAL_M - 0.1) == 0.0
    assert wide_heading(view, params, 0.0, 1.5, 10.0) == 0.0


def test_a_wall_ahead_and_a_doorway_on_the_line_leave_the_heading_alone(lidar_config: RoverConfig) -> None:
    """Not a pass: a wall across the line is the planner's to go round, and a 1.4 m doorway the
    line runs through is the way (every heading that misses its middle runs nearer a jamb)."""
    wall, params = _view_from_origin(lidar_config, (2.0, -3.0, 2.5, 3.0))
    assert wide_heading(wall, params, 0.0, 10.0, 10.0) == 0.0
    door, params = _view_from_origin(lidar_config, (2.0, -3.0, 2.5, -0.7), (2.0, 0.7, 2.5, 3.0))
    assert wide_heading(door, params, 0.0, 10.0, 10.0) == 0.0


def test_a_wall_s_end_is_a_lone_tip_unless_a_jamb_closer_than_the_follow_corridor_lies_past_it(
        lidar_config: RoverConfig) -> None:
    """Beside a wall's end at radius + follow margin (0.75 m), heading on past it: with nothing
    beyond, or the next wall 2 m on, the follower rounds the end as a tip; with the next wall
    1.4 m on (a door narrower than the 1.5 m follow corridor) it is a gap's mouth."""
    follower = BoundaryFollower(PlannerParams())
    alone, _ = _view_from_origin(lidar_config, (-3.0, 0.75, 0.0, 0.95))
    assert follower._lone_tip(alone, 0.0)
    wide, _ = _view_from_origin(lidar_config, (-3.0, 0.75, 0.0, 0.95), (2.0, 0.75, 5.0, 0.95))
    assert follower._lone_tip(wide, 0.0)
    door, _ = _view_from_origin(lidar_config, (-3.0, 0.75, 0.0, 0.95), (1.4, 0.75, 4.4, 0.95))
    assert not follower._lone_tip(door, 0.0)
