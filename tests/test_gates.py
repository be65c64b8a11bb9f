"""The control tick's gates one by one (rover_iba/gates/), the pipeline that orders them, and the
geometry of setpoints that are safe to run until the autopilot's own timeout."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_iba.config import RoverConfig
from rover_iba.gates import (
    PASS,
    End,
    LifetimeGate,
    LinkGate,
    OrdersGate,
    Pass,
    PauseGate,
    PilotGate,
    Pipeline,
    PoseGate,
    RangeGate,
    StaleGate,
    StallGate,
    Stop,
    Tick,
)
from rover_iba.mavlink.dialect import RoverMode
from rover_iba.orders import Goal, Orders
from rover_iba.range_picture import RangeSnapshot
from rover_iba.sanity import PoseCheck
from rover_iba.sensing import RangeSimulator
from rover_iba.setpoint_safety import arc_samples, bounded_speed, free_length_m, obstacle_points, safe_speed_mps
from rover_iba.types import PlanStatus, Point2D, Pose2D, RangeScan, VelocityCommand
from rover_iba.vanish import VanishGuard
from rover_iba.world import World, world_from_dict


class Said:
    """A recording Announcer."""

    def __init__(self) -> None:
        self.texts: list[str] = []
        self.events: list[tuple[str, dict[str, Any]]] = []
        self.once: set[str] = set()

    def say(self, text: str, severity: int, once: str | None = None) -> None:
        if once is not None:
            if once in self.once:
                return
            self.once.add(once)
        self.texts.append(text)

    def forget(self, once: str) -> None:
        self.once.discard(once)

    def said(self, once: str) -> bool:
        return once in self.once

    def notify(self, event: str, **fields: Any) -> None:
        self.events.append((event, fields))


def ring(ranges: list[float] | np.ndarray, fov_deg: float | None = None, max_m: float = 12.0) -> RangeScan:
    n = len(ranges)
    b = [((i * 2 * math.pi / n) + math.pi) % (2 * math.pi) - math.pi for i in range(n)]
    fov = math.radians(fov_deg) if fov_deg is not None else 2 * math.pi / n
    return RangeScan.from_sequences(b, [fov] * n, list(ranges), [0.2] * n, [max_m] * n)


FREE = ring([math.inf] * 72)


def tick(now: float = 10.0, **kw: Any) -> Tick:
    base = dict(now_s=now, late_s=0.1, link_age_s=0.05, link_closed=False, mode=RoverMode.GUIDED, armed=True,
                pose=Pose2D(0.0, 0.0, 0.0), pose_age_s=0.05, pose_t_s=now - 0.05, pose_boot_ms=int(now * 1000),
                latest_boot_ms=int(now * 1000), ranges=RangeSnapshot(FREE, now - 0.05, now - 0.05, "obstacle_distance"),
                commanded_mps=0.3)
    base.update(kw)
    return Tick(**base)


# --- the gates ------------------------------------------------------------------------------------

def test_orders_a_new_goal_replans_and_a_hold_ends_the_goal() -> None:
    orders, said = Orders(), Said()
    gate = OrdersGate(orders, orders.version, said)
    assert gate.check(tick()) is PASS
    orders.set_goal(Goal("g2", Point2D(5.0, 1.0)))
    v = gate.check(tick())
    assert isinstance(v, Pass) and v.replan and v.goal is not None and v.goal.point == Point2D(5.0, 1.0)
    assert gate.check(tick()) is PASS                     # acted on once
    orders.command("hold")
    v = gate.check(tick(link_closed=True))                # orders need no data, not even a link
    assert isinstance(v, End) and v.outcome is None


def test_link_lost_stops_reports_once_and_ends_after_the_grace() -> None:
    said = Said()
    gate = LinkGate(timeout_s=1.0, exit_after_s=3.0, stale_s=0.5, say=said)
    assert gate.check(tick(now=10.0)) is PASS
    assert gate.check(tick(now=11.5, link_age_s=1.5)) == Stop("link lost")
    assert gate.check(tick(now=11.6, link_age_s=1.6)) == Stop("link lost")
    assert [e for e, _ in said.events] == ["failsafe"]     # reported once
    # heard again but the pose is old: the tick goes on (to the pilot gate, then the stale gate
    # that stops it); said "back" only once pose and ranges are fresh
    assert gate.check(tick(now=12.0, pose_age_s=2.0)) is PASS
    assert not said.texts[-1].startswith("link to the autopilot back")
    assert gate.check(tick(now=12.1)) is PASS
    assert said.texts[-1].startswith("link to the autopilot back")
    gate.check(tick(now=20.0, link_age_s=1.2))
    v = gate.check(tick(now=23.5, link_age_s=4.7))
    assert isinstance(v, End) and v.outcome == 4
    assert isinstance(gate.check(tick(now=30.0, link_closed=True)), End)


def test_a_stall_of_the_service_is_not_a_lost_link_but_a_dead_link_is_found_at_the_next_tick() -> None:
    said = Said()
    gate = LinkGate(timeout_s=1.0, exit_after_s=3.0, stale_s=0.5, say=said)
    # the process was away 2 s: the socket's backlog is not read yet, the link looks 2.05 s old
    assert gate.check(tick(now=12.0, late_s=2.0, link_age_s=2.05)) is PASS
    assert not said.events
    assert gate.check(tick(now=12.1, link_age_s=0.02)) is PASS          # the backlog was read: fine
    # the same stall with a link that really died: lost at the next tick, on time
    assert gate.check(tick(now=20.0, late_s=2.0, link_age_s=2.05)) is PASS
    assert gate.check(tick(now=20.1, link_age_s=2.15)) == Stop("link lost")
    assert [e for e, _ in said.events] == ["failsafe"]


def test_a_tick_late_by_less_than_the_link_timeout_is_stopped_by_the_stale_gate() -> None:
    said = Said()
    p = Pipeline([LinkGate(1.0, 3.0, 0.5, said), PilotGate(), StallGate(1.0, 0.5, said), StaleGate(0.5, said)])
    v = p.run(tick(now=12.0, late_s=0.8, link_age_s=1.3, pose_age_s=1.3))
    assert isinstance(v, Stop) and "pose" in v.reason


def test_a_pilot_who_took_the_rover_during_a_dropout_ends_the_goal_when_the_link_returns() -> None:
    said = Said()
    p = Pipeline([LinkGate(1.0, 3.0, 0.5, said), PilotGate(), StaleGate(0.5, said)])
    assert p.run(tick(now=11.5, link_age_s=1.5)) == Stop("link lost")
    v = p.run(tick(now=12.0, mode=RoverMode.MANUAL, pose_age_s=2.0))   # back, data still stale
    assert isinstance(v, End) and v.outcome == 5


def test_every_lost_link_is_reported_even_after_a_goal_ended_during_one() -> None:
    said = Said()
    first = LinkGate(1.0, 3.0, 0.5, said)
    first.check(tick(now=11.5, link_age_s=1.5))
    assert isinstance(first.check(tick(now=15.0, link_age_s=5.0)), End)      # that goal ends lost
    second = LinkGate(1.0, 3.0, 0.5, said)                                 # the next goal
    assert second.check(tick(now=20.0)) is PASS                             # healthy: a new episode
    second.check(tick(now=22.0, link_age_s=1.5))
    assert [e for e, _ in said.events] == ["failsafe", "failsafe"]


def test_the_pilot_taking_the_rover_ends_the_goal() -> None:
    gate = PilotGate()
    assert gate.check(tick()) is PASS
    v = gate.check(tick(mode=RoverMode.MANUAL))
    assert isinstance(v, End) and v.outcome == 5 and "MANUAL" in v.message
    v = gate.check(tick(armed=False))
    assert isinstance(v, End) and "disarmed" in v.message


def test_after_a_stall_only_data_stamped_after_it_counts() -> None:
    said = Said()
    gate = StallGate(late_s=1.0, stale_s=0.5, say=said)
    gate.observe(tick(now=10.0))
    assert gate.check(tick(now=10.0)) is PASS
    late = tick(now=13.0, late_s=3.0, pose_boot_ms=10_000, latest_boot_ms=10_000)
    gate.observe(late)
    assert gate.stalls == 1 and said.events[-1][0] == "failsafe"
    assert gate.check(late) == Stop("service stalled")          # the pose in the socket is old
    fresh_pose = tick(now=13.1, pose_boot_ms=12_600, pose_t_s=13.05,
                      ranges=RangeSnapshot(FREE, 13.0, 13.0, "obstacle_distance"))
    assert gate.check(fresh_pose) == Stop("service stalled")    # ranges older than that pose
    fresh = replace(fresh_pose, now_s=13.2, ranges=RangeSnapshot(FREE, 13.15, 13.15, "obstacle_distance"))
    assert gate.check(fresh) is PASS
    assert said.texts[-1] == "fresh data after the stall: driving on"


def test_stale_pose_or_ranges_stop_and_say_it_once_per_episode() -> None:
    said = Said()
    gate = StaleGate(0.5, said)
    assert gate.check(tick(pose_age_s=0.6)) == Stop("stale pose")
    assert gate.check(tick(pose_age_s=0.7)) == Stop("stale pose")
    assert gate.check(tick(ranges=None)) == Stop("stale ranges")
    assert len(said.texts) == 1 and len(said.events) == 1
    assert gate.check(tick()) is PASS
    assert gate.check(tick(pose=None)) == Stop("stale pose")
    assert len(said.texts) == 2                                 # a new episode


def test_pause_holds_still_and_resume_plans_afresh() -> None:
    orders, said = Orders(), Said()
    orders.set_goal(Goal("g", Point2D(3.0, 0.0)))
    gate = PauseGate(orders, said)
    orders.command("stop")
    assert gate.check(tick()) == Stop("paused")
    orders.command("resume")
    v = gate.check(tick())
    assert isinstance(v, Pass) and v.replan
    assert said.texts == ["stopped by the operator", "resumed"]


def test_a_pose_jump_stops_replans_and_forgets() -> None:
    gate = PoseGate(PoseCheck(0.44, 0.5, 1.5), Said())
    assert gate.check(tick(now=10.0)) is PASS
    v = gate.check(tick(now=10.1, pose=Pose2D(4.0, 0.0, 0.0)))
    assert v == Stop("pose jumped", replan=True, forget=True) and gate.jumps == 1


def test_the_range_gate_holds_a_sector_that_vanished_in_front_of_the_rover() -> None:
    said = Said()
    gate = RangeGate(said, vanish=VanishGuard())
    sectors = [2.0] + [np.inf] * 7                     # ArduPilot's 8 proximity sectors
    assert gate.check(tick(ranges=RangeSnapshot(ring(sectors, 45.0), 9.95, 9.95, "distance_sensor"))) is PASS
    blank = [np.inf] * 8                               # the front sector now says "nothing"
    v = gate.check(tick(ranges=RangeSnapshot(ring(blank, 45.0), 10.05, 10.05, "distance_sensor")))
    assert isinstance(v, Pass) and v.scan is not None
    assert v.scan.range_m[0] == pytest.approx(2.0, abs=0.05)
    assert gate.held_beams == 1 and "no data looks like free space" in said.texts[-1]


def test_a_narrow_lidar_slot_passing_an_edge_is_believed() -> None:
    gate = RangeGate(Said(), vanish=VanishGuard())
    wall = np.full(72, np.inf)
    wall[0:3] = 2.0
    gate.check(tick(ranges=RangeSnapshot(ring(wall), 9.95, 9.95, "obstacle_distance")))
    wall[0] = np.inf                                   # the slot swept past a jamb: a lidar says no-data itself
    assert gate.check(tick(ranges=RangeSnapshot(ring(wall), 10.05, 10.05, "obstacle_distance"))) is PASS


# --- the pipeline ---------------------------------------------------------------------------------

class Recorder:
    def __init__(self, name: str, verdict: Pass | Stop | End) -> None:
        self.name, self.verdict = name, verdict
        self.observed = 0
        self.checked = 0
        self.forgotten = 0

    def observe(self, tick: Tick) -> None:
        self.observed += 1

    def check(self, tick: Tick) -> Pass | Stop | End:
        self.checked += 1
        return self.verdict

    def forget(self) -> None:
        self.forgotten += 1


def test_the_pipeline_stops_at_the_first_stop_but_every_gate_observes() -> None:
    a, b, c = Recorder("a", PASS), Recorder("b", Stop("b says", forget=True)), Recorder("c", PASS)
    p = Pipeline([a, b, c])
    assert p.run(tick()) == Stop("b says", forget=True)
    assert (a.observed, b.observed, c.observed) == (1, 1, 1)
    assert (a.checked, b.checked, c.checked) == (1, 1, 0)
    assert (a.forgotten, b.forgotten, c.forgotten) == (1, 1, 1)
    assert p.stops == {"b says": 1}


def test_a_new_goal_that_meets_a_stop_is_kept_for_the_next_passing_tick() -> None:
    orders, said = Orders(), Said()
    stale = StaleGate(0.5, said)
    p = Pipeline([OrdersGate(orders, orders.version, said), stale])
    orders.set_goal(Goal("g", Point2D(7.0, 0.0)))
    assert p.run(tick(pose_age_s=1.0)) == Stop("stale pose")
    assert p.replan                                           # kept
    goal = p.take_goal()
    assert goal is not None and goal.point == Point2D(7.0, 0.0)
    v = p.run(tick())
    assert isinstance(v, Pass) and v.replan
    p.planned()
    assert not p.replan


# --- commands safe to run until the autopilot's timeout ------------------------------------------

def test_head_on_at_the_meet_distance_the_speed_is_what_3_s_and_braking_allow() -> None:
    wall = ring([1.0 if abs(((i * 5 + 180) % 360) - 180) <= 30 else math.inf for i in range(72)])
    gate = LifetimeGate(3.0, radius_m=0.3, min_margin_m=0.08, decel_mps2=1.0)
    cmd = gate.bound(VelocityCommand(0.44, 0.0), wall)
    free = 1.0 - 0.38
    assert safe_speed_mps(free - 0.05, 3.1, 1.0) <= cmd.speed_mps <= safe_speed_mps(free, 3.1, 1.0)  # one 5 cm sample
    assert 0.15 < cmd.speed_mps < 0.22
    assert cmd.speed_mps * 3.1 + cmd.speed_mps ** 2 / 2 <= free + 0.05 + 1e-9
    assert gate.limited == 1


def test_a_wall_beside_a_straight_path_costs_nothing_but_a_turn_into_it_is_slowed() -> None:
    side = ring([0.8 / math.sin(math.radians(i * 5)) if 10 <= i * 5 <= 170 else math.inf
                 for i in range(72)])                       # a long straight wall 0.8 m to the right
    gate = LifetimeGate(3.0, 0.3, 0.08, 1.0)
    assert gate.bound(VelocityCommand(0.44, 0.0), side) == VelocityCommand(0.44, 0.0)
    turned = gate.bound(VelocityCommand(0.44, 0.4), side)          # turning right, toward it
    assert turned.speed_mps < 0.44
    assert turned.yaw_rate_radps / turned.speed_mps == pytest.approx(0.4 / 0.44)   # the same curve, slower
    away = gate.bound(VelocityCommand(0.44, -0.4), side)           # away from it: free
    assert away == VelocityCommand(0.44, -0.4)


def test_nose_to_a_wall_it_turns_on_the_spot_instead_and_stops_pass_untouched() -> None:
    close = ring([0.4 if abs(((i * 5 + 180) % 360) - 180) <= 40 else math.inf for i in range(72)])
    gate = LifetimeGate(3.0, 0.3, 0.08, 1.0)
    cmd = gate.bound(VelocityCommand(0.3, 0.5), close)
    assert cmd.speed_mps == 0.0 and cmd.yaw_rate_radps == 0.5 and gate.pivoted == 1
    done = VelocityCommand.stop(PlanStatus.REACHED, "done")
    assert gate.bound(done, close) is done
    assert LifetimeGate(0.0, 0.3, 0.08, 1.0).bound(VelocityCommand(0.44, 0.0), close) == VelocityCommand(0.44, 0.0)


def test_reversing_looks_behind() -> None:
    behind = ring([0.9 if abs(((i * 5) % 360) - 180) <= 20 else math.inf for i in range(72)])
    v, _, limited = bounded_speed(-0.3, 0.0, obstacle_points(behind), 3.0, 0.38, 1.0)
    assert limited and -0.3 < v < 0.0
    v, _, limited = bounded_speed(0.3, 0.0, obstacle_points(behind), 3.0, 0.38, 1.0)
    assert not limited


def test_on_a_circle_tighter_than_the_need_the_free_length_is_measured_along_the_circle() -> None:
    # k = 10/m: one turn is 0.63 m; asked for 2 m, with a point on the circle three quarters round
    k = 10.0
    a = 1.5 * math.pi
    pts = np.array([[math.sin(a) / k, (1.0 - math.cos(a)) / k]])
    free = free_length_m(pts, k, 1.0, 2.0, 0.05)
    assert 0.3 < free < 0.75 * math.tau / k      # short of the point, not 2 m x the same fraction


def test_a_wide_sector_counts_as_an_obstacle_anywhere_in_its_arc() -> None:
    sectors = ring([math.inf, 1.5, math.inf, math.inf, math.inf, math.inf, math.inf, math.inf], fov_deg=45.0)
    pts = obstacle_points(sectors)
    bearings = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    assert bearings.min() == pytest.approx(22.5, abs=0.1) and bearings.max() == pytest.approx(67.5, abs=0.1)


@settings(max_examples=200, deadline=None)
@given(v=st.floats(0.05, 0.6), w=st.floats(-1.5, 1.5),
       ranges=st.lists(st.one_of(st.just(math.inf), st.floats(0.45, 6.0)), min_size=72, max_size=72))
def test_property_a_bounded_command_run_to_the_timeout_keeps_its_distance(v: float, w: float,
                                                                         ranges: list[float]) -> None:
    scan = ring(ranges)
    pts = obstacle_points(scan)
    v2, w2, _ = bounded_speed(v, w, pts, 3.0, 0.38, 1.0)
    if v2 == 0.0:
        return                                      # a turn on the spot sweeps nothing
    # the rover runs it for 3.1 s, then brakes at 1 m/s^2 on the same curve
    length = abs(v2) * 3.1 + v2 * v2 / 2.0
    x, y = arc_samples(w2 / v2, 1.0, length)
    d = np.sqrt((x[:, None] - pts[None, :, 0]) ** 2 + (y[:, None] - pts[None, :, 1]) ** 2).min(axis=1) \
        if len(pts) else np.array([np.inf])
    start = float(d[0])
    assert float(d.min()) >= min(0.38, start - 0.01) - 0.06   # within one 5 cm sample of the rule


# --- the vanish guard -----------------------------------------------------------------------------

def test_a_sector_that_jumps_to_nothing_is_held_until_the_rover_turns_away() -> None:
    g = VanishGuard()
    sectors = [2.0] + [math.inf] * 7
    g.filter(Pose2D(0, 0, 0), ring(sectors, fov_deg=45.0))
    blank = ring([math.inf] * 8, fov_deg=45.0)
    s, held = g.filter(Pose2D(0.1, 0, 0), blank)             # 10 cm closer, the front sector says nothing
    assert held == 1 and s.range_m[0] == pytest.approx(1.9, abs=0.1)
    s, held = g.filter(Pose2D(0.1, 0, math.radians(90)), blank)   # turned 90 degrees: the block left the sector
    assert held == 0 and s.range_m[0] == math.inf
    s, held = g.filter(Pose2D(0.1, 0, 0), blank)             # and it is not held again
    assert held == 0


def test_an_obstacle_seen_receding_is_not_held_and_a_new_reading_replaces_the_memory() -> None:
    g = VanishGuard()
    for r in (2.0, 4.0, 7.0, 11.5):                           # seen going away: nothing to hold
        g.filter(Pose2D(0, 0, 0), ring([r] + [math.inf] * 7, fov_deg=45.0, max_m=12.0))
    s, held = g.filter(Pose2D(0, 0, 0), ring([math.inf] * 8, fov_deg=45.0))
    assert held == 1 and s.range_m[0] == pytest.approx(11.5, abs=0.1)   # the last step is still a jump
    s, held = g.filter(Pose2D(0, 0, 0), ring([3.0] + [math.inf] * 7, fov_deg=45.0))
    assert held == 0 and s.range_m[0] == 3.0
    g.clear()
    s, held = g.filter(Pose2D(0, 0, 0), ring([math.inf] * 8, fov_deg=45.0))
    assert held == 0


def _front_sector(front_m: float) -> RangeScan:
    return ring([front_m] + [math.inf] * 7, 45.0)


def test_a_held_sector_stays_held_while_the_rover_drives_at_it_and_goes_when_it_turns_away() -> None:
    """Driving straight at a block whose sector went blank must keep the block (the arc widens
    beyond the cone as the rover nears it; counting arc points dropped it 40 % of the way there,
    and a genuine-SITL run drove into the block). Turning away lets it go once the arc covers
    less than half the sector, also when the rover turns right round inside the arc's chord."""
    guard = VanishGuard()
    guard.filter(Pose2D(0.0, 0.0, 0.0), _front_sector(4.5))
    for x in np.arange(0.0, 3.7, 0.3):
        scan, held = guard.filter(Pose2D(float(x), 0.0, 0.0), _front_sector(math.inf))
        assert held == 1 and scan.range_m[0] == pytest.approx(4.5 - x, abs=0.01), x
    # 0.9 m from the remembered arc, it spans about 144 degrees: turned 60 degrees the sector still
    # looks at it; turned 100 degrees it covers less than half the sector
    _, held = guard.filter(Pose2D(3.6, 0.0, math.radians(60.0)), _front_sector(math.inf))
    assert held == 1
    scan, held = guard.filter(Pose2D(3.6, 0.0, math.radians(100.0)), _front_sector(math.inf))
    assert held == 0 and scan.range_m[0] == math.inf
    spun = VanishGuard()                           # stopped 0.3 m short, inside the arc's chord, turned round
    spun.filter(Pose2D(0.0, 0.0, 0.0), _front_sector(4.5))
    assert spun.filter(Pose2D(4.2, 0.0, 0.0), _front_sector(math.inf))[1] == 1
    assert spun.filter(Pose2D(4.2, 0.0, math.pi), _front_sector(math.inf))[1] == 0
    # the same reading twice from 1 cm apart: two arcs, each judged alone (together they
    # covered the cone at any heading and the hold never went: a helper's review)
    twice = VanishGuard()
    twice.filter(Pose2D(0.0, 0.0, 0.0), _front_sector(4.5))
    twice.filter(Pose2D(0.01, 0.0, 0.0), _front_sector(4.5))
    assert twice.filter(Pose2D(4.2, 0.0, math.pi), _front_sector(math.inf))[1] == 0
    far = VanishGuard()                            # from where it was seen, half the sector's width
    far.filter(Pose2D(0.0, 0.0, 0.0), _front_sector(4.5))
    assert far.filter(Pose2D(0.0, 0.0, math.radians(20.0)), _front_sector(math.inf))[1] == 1
    assert far.filter(Pose2D(0.0, 0.0, math.radians(25.0)), _front_sector(math.inf))[1] == 0


def _walls_world(obstacles: list[tuple[float, float, float, float]]) -> World:
    return world_from_dict({
        "name": "walls", "start": {"x_m": 0.0, "y_m": 0.0, "yaw_deg": 0.0}, "goal": {"x_m": 20.0, "y_m": 0.0},
        "boundary": {"points": [[-5.0, -30.0], [60.0, -30.0], [60.0, 30.0], [-5.0, 30.0]]},
        "obstacles": [{"kind": "polygon", "points": [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]}
                      for x0, x1, y0, y1 in obstacles]})


def _box(x0: float, x1: float, y0: float, y1: float) -> tuple[float, float, float, float]:
    return (x0, x1, y0, y1)


# (what, obstacles, poses, the first blanked pose, steps the reading stays frozen before it goes
# blank): a front sector blanked in front of a real obstacle, as ArduPilot sends one with no
# data (the last distance for 1.3-1.9 s, then max_distance; or at once, with no valid slot). A
# "handover" rule tried on 2026-12-25 (let the jump go where the side sectors see the arc's ends)
# was found by helpers' reviews to let every one of these go, so it was not kept: a sector that
# looks into a doorway about as wide as its cone reads just what a blanked sector reads.
STRAIGHT = [Pose2D(float(x), 0.0, 0.0) for x in np.arange(6.0, 9.0, 0.05)]
BLANKED = [
    ("a wide block", [_box(10.0, 12.0, -4.0, 4.0)], STRAIGHT, 20, 0),
    ("a wide block, its reading frozen 1.5 s first", [_box(10.0, 12.0, -4.0, 4.0)],
     [Pose2D(float(x), 0.0, 0.0) for x in np.arange(4.0, 9.0, 0.044)], 30, 15),
    ("a block with the followed wall on one side", [_box(10.0, 12.0, -4.0, 4.0), _box(-5.0, 9.5, -1.1, -0.8)],
     STRAIGHT, 20, 0),
    ("a post with a box to one side", [_box(9.9, 10.1, -0.1, 0.1), _box(7.0, 9.0, 1.0, 1.3)], STRAIGHT, 20, 0),
    ("a dead end 1.6 m wide", [_box(10.0, 10.3, -1.1, 1.1), _box(0.0, 10.0, 0.8, 1.1), _box(0.0, 10.0, -1.1, -0.8)],
     [Pose2D(float(x), 0.0, 0.0) for x in np.arange(7.0, 9.2, 0.05)], 20, 0),
    ("a wide block 0.9 m ahead", [_box(10.0, 12.0, -4.0, 4.0)],
     [Pose2D(float(x), 0.0, 0.0) for x in np.arange(9.0, 9.45, 0.05)], 2, 0),
    ("a wide block, turning on the spot", [_box(10.0, 12.0, -4.0, 4.0)],
     [Pose2D(8.0, 0.0, math.radians(3.0 * k)) for k in range(12)], 3, 0),
]


@pytest.mark.parametrize(("what", "boxes", "poses", "blank_from", "frozen"), BLANKED, ids=[b[0] for b in BLANKED])
def test_a_blanked_front_sector_before_a_real_obstacle_is_held(ardupilot8_config: RoverConfig, what: str,
                                                               boxes: list[tuple[float, float, float, float]],
                                                               poses: list[Pose2D], blank_from: int,
                                                               frozen: int) -> None:
    w = _walls_world(boxes)
    sim, guard = RangeSimulator(ardupilot8_config.sensors), VanishGuard()
    stale = math.nan
    for k, pose in enumerate(poses):
        raw = sim.scan(w.solids, pose)
        front = float(raw.range_m[0])
        if k == blank_from - frozen:
            stale = front
        if k >= blank_from - frozen:
            front = stale if k < blank_from else math.inf
        raw = replace(raw, range_m=np.concatenate(([front], np.asarray(raw.range_m)[1:])))
        scan, held = guard.filter(pose, raw)
        turning = pose.yaw_rad != poses[0].yaw_rad
        if k == blank_from or (k > blank_from and not turning):
            assert held >= 1 and math.isfinite(scan.range_m[0]), (what, pose)   # (others may be held too)


def test_a_blanked_sector_in_front_of_a_wide_block_is_held_all_the_way(ardupilot8_config: RoverConfig) -> None:
    """Driving on at the block, the held range is its face's: to 0.8 m short of it."""
    w = _walls_world([(10.0, 12.0, -4.0, 4.0)])
    sim, guard = RangeSimulator(ardupilot8_config.sensors), VanishGuard()
    for x in np.arange(6.0, 9.2, 0.05):
        raw = sim.scan(w.solids, Pose2D(float(x), 0.0, 0.0))
        if x >= 7.0:
            raw = replace(raw, range_m=np.concatenate(([math.inf], np.asarray(raw.range_m)[1:])))
        scan, held = guard.filter(Pose2D(float(x), 0.0, 0.0), raw)
        if x >= 7.0:
            assert held == 1 and scan.range_m[0] == pytest.approx(10.0 - x, abs=0.1), x


def test_a_sector_blanked_after_its_stale_second_holds_the_block_where_it_is(ardupilot8_config: RoverConfig) -> None:
    """ArduPilot repeats a sector's last distance for 1.3-1.9 s before it sends max_distance. The
    arc is placed from where that distance first came, not from the last pose: placed from the
    last, the block was held 0.6 m beyond its face (a helper's review, 2.00 m against 1.38 m)."""
    w = _walls_world([_box(10.0, 12.0, -4.0, 4.0)])
    sim, guard = RangeSimulator(ardupilot8_config.sensors), VanishGuard()
    poses = [Pose2D(float(x), 0.0, 0.0) for x in np.arange(4.0, 9.0, 0.044)]
    stale = math.nan
    for k, pose in enumerate(poses):
        raw = sim.scan(w.solids, pose)
        front = float(raw.range_m[0])
        if k == 40:
            stale = front                  # the sensor stops feeding the sector here (4.2 m off)
        if k >= 40:
            front = stale if k < 55 else math.inf
        scan, held = guard.filter(pose, replace(raw, range_m=np.concatenate(([front], np.asarray(raw.range_m)[1:]))))
        if k >= 55:
            assert held >= 1 and (10.0 - pose.x_m) - 0.3 <= scan.range_m[0] <= (10.0 - pose.x_m) + 0.05, \
                (pose, scan.range_m[0])
    assert k >= 100   # (driven on to 1 m short of the block, held all the way)
