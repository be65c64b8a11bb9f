"""The planner's memory of what was sensed (rover_iba/planners/memory.py) and what iba does with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rover_iba.bench.runner import EpisodeResult, run_episode
from rover_iba.config import RoverConfig
from rover_iba.planners.base import PlannerParams
from rover_iba.planners.boundary import RangeView
from rover_iba.planners.bug_core import LEFT_TURN, RIGHT_TURN
from rover_iba.planners.iba import Ring, narrow_hits, sensed_points, side_of_route
from rover_iba.planners.memory import CAP, CELL_M, OCCUPIED, ObstacleMemory
from rover_iba.sensing import RangeSimulator
from rover_iba.types import Observation, Point2D, Pose2D, RangeScan
from rover_iba.world import World, world_from_dict


def wall(memory: ObstacleMemory, t: float, x0: float, x1: float, y: float, times: int = 2) -> None:
    xs = np.arange(x0, x1, 0.05)
    for k in range(times):
        memory.sense(t + k, xs, np.full(len(xs), y), np.zeros(0), np.zeros(0))


def test_a_return_seen_is_remembered_and_seen_free_is_forgotten() -> None:
    m = ObstacleMemory(Point2D(0, 0), Point2D(20, 0))
    m.sense(0.0, np.array([5.0]), np.array([1.0]), np.zeros(0), np.zeros(0))
    cell = m.cell(Point2D(5.0, 1.0))
    assert cell is not None and m.occupied(0.0)[cell]
    # free readings through that cell (nothing hit nearby this time) wear it away
    for k in range(OCCUPIED):
        m.sense(1.0 + k, np.zeros(0), np.zeros(0), np.array([5.0]), np.array([1.0]))
    assert not m.occupied(5.0)[cell]


def test_a_free_reading_next_to_a_hit_of_the_same_scan_clears_nothing() -> None:
    m = ObstacleMemory(Point2D(0, 0), Point2D(20, 0))
    wall(m, 0.0, 4.0, 6.0, 1.0, times=1)
    cell = m.cell(Point2D(5.0, 1.0))
    assert cell is not None
    before = int(m.score[cell])
    # a grazing ray: free samples a few cm beside the wall, in the same scan as a hit on it
    m.sense(2.0, np.array([5.0]), np.array([1.0]), np.full(10, 5.0), np.linspace(0.95, 1.05, 10))
    assert int(m.score[cell]) == min(CAP, before + 3)


def test_forgotten_after_its_age() -> None:
    m = ObstacleMemory(Point2D(0, 0), Point2D(20, 0), max_age_s=10.0)
    wall(m, 0.0, 4.0, 6.0, 1.0)
    cell = m.cell(Point2D(5.0, 1.0))
    assert cell is not None and m.occupied(5.0)[cell] and not m.occupied(20.0)[cell]


def test_the_known_way_goes_round_the_short_side_and_keeps_the_margin() -> None:
    m = ObstacleMemory(Point2D(0, 0), Point2D(20, 0))
    wall(m, 0.0, 10.0, 10.05, 0.0)                   # a point...
    ys = np.arange(-6.0, 2.0, 0.05)                  # ... then a wall across the line, longer to the west
    for k in range(2):
        m.sense(float(k), np.full(len(ys), 10.0), ys, np.zeros(0), np.zeros(0))
    route = m.plan(2.0, Point2D(20, 0), Point2D(0, 0), 0.3, 0.08, 0.45)
    assert route is not None
    path = route.path(Point2D(0, 0), max_cells=400)
    assert path[-1].distance_to(Point2D(20, 0)) < 0.3
    crossing = min(path, key=lambda p: abs(p.x_m - 10.0))
    assert crossing.y_m > 2.0                        # round the east end, the short way
    assert crossing.y_m - 2.0 >= 0.3 + 0.45 - 0.2    # the follow margin kept (within a cell)
    assert route.cost_at(Point2D(0, 0)) < 30.0


def test_a_closed_ring_round_the_goal_leaves_no_known_way_but_a_gap_does() -> None:
    def ring(gap: bool) -> ObstacleMemory:
        m = ObstacleMemory(Point2D(0, 0), Point2D(20, 0))
        a = np.linspace(0, 2 * math.pi, 400, endpoint=False)
        if gap:
            a = a[(a > 0.3) & (a < 2 * math.pi - 0.3)]   # about 1.2 m open on the west side
        for k in range(2):
            m.sense(float(k), 20.0 + 2.0 * np.cos(a + math.pi), 2.0 * np.sin(a + math.pi), np.zeros(0), np.zeros(0))
        return m
    assert ring(gap=False).plan(2.0, Point2D(20, 0), Point2D(0, 0), 0.3, 0.08, 0.45) is None
    assert ring(gap=True).plan(2.0, Point2D(20, 0), Point2D(0, 0), 0.3, 0.08, 0.45) is not None


def test_walled_off_needs_returns_seen_twice_with_no_cell_open_through_them() -> None:
    goal = Point2D(20, 0)

    def ring(times: int, gap_m: float = 0.0, direct: bool = True) -> ObstacleMemory:
        m = ObstacleMemory(Point2D(0, 0), goal)
        a = np.linspace(0, 2 * math.pi, 400, endpoint=False)
        a = a[np.abs(np.remainder(a + math.pi, 2 * math.pi) - math.pi) >= gap_m / 2.0 / 2.0]   # radius 2 m
        for k in range(times):
            m.sense(float(k), 20.0 + 2.0 * np.cos(a + math.pi), 2.0 * np.sin(a + math.pi), np.zeros(0), np.zeros(0),
                    direct=len(a) if direct else 0)
        return m
    assert not ring(2, direct=False).walled_off(2.0, goal, Point2D(0, 0))   # points filled in: no proof
    assert ring(2).walled_off(2.0, goal, Point2D(0, 0))
    assert not ring(1).walled_off(2.0, goal, Point2D(0, 0))            # seen once: not confirmed
    assert ring(2, gap_m=0.3).walled_off(2.0, goal, Point2D(0, 0))      # no whole cell free in it
    assert not ring(2, gap_m=0.4).walled_off(2.0, goal, Point2D(0, 0))  # a cell open through it
    # too narrow for the body with its margin in the planner's eyes, still no proof
    assert ring(2, gap_m=0.6).plan(2.0, goal, Point2D(0, 0), 0.3, 0.08, 0.45) is None
    # where the rover could not pass (block) is not a wall seen: blocking the gap never closes it
    m = ring(2, gap_m=0.6)
    assert not m.walled_off(2.0, goal, Point2D(0, 0))
    m.block([Point2D(18.0, y) for y in np.linspace(-0.4, 0.4, 9)], 2.0, spread=1)
    assert not m.walled_off(2.0, goal, Point2D(0, 0))
    # times that float32 rounds up still count the walls seen at them
    m = ObstacleMemory(Point2D(0, 0), goal)
    a = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    for t in (1.1, 2.7):
        m.sense(t, 20.0 + 2.0 * np.cos(a), 2.0 * np.sin(a), np.zeros(0), np.zeros(0), direct=len(a))
    assert float(np.float32(2.7)) > 2.7 and m.walled_off(2.7, goal, Point2D(0, 0))


def test_the_edge_of_the_memory_is_open_space_not_a_wall() -> None:
    """A long mission: the memory's square (200 m at most) ends 2.5 m past the goal, and the
    goal sits in a U of walls open toward that edge. Beyond the edge nothing is known, so the
    way round the arms' ends is open (found by review: the edge closed the U)."""
    m = ObstacleMemory(Point2D(0, 0), Point2D(195, 0))
    edge = m.x0 + m.n * m.cell_m
    assert edge < 200.0
    back = np.linspace(-3.0, 3.0, 61)
    arm = np.arange(192.0, edge + 1.0, 0.05)
    x = np.concatenate((np.full_like(back, 192.0), arm, arm))
    y = np.concatenate((back, np.full_like(arm, 3.0), np.full_like(arm, -3.0)))
    for k in range(3):
        m.sense(float(k), x, y, np.zeros(0), np.zeros(0), direct=len(x))
    assert not m.walled_off(3.0, Point2D(195, 0), Point2D(0, 0))
    m.sense(3.0, np.full(61, edge - 0.3), back, np.zeros(0), np.zeros(0), direct=61)   # the U closed
    m.sense(4.0, np.full(61, edge - 0.3), back, np.zeros(0), np.zeros(0), direct=61)
    assert m.walled_off(5.0, Point2D(195, 0), Point2D(0, 0))


def test_a_line_toward_a_remembered_wall_is_not_clear_but_moving_away_from_one_is() -> None:
    m = ObstacleMemory(Point2D(0, 0), Point2D(20, 0))
    wall(m, 0.0, -3.0, 3.0, 5.0)
    assert not m.line_clear(Point2D(0, 0), Point2D(0, 8), 0.38)
    assert m.line_clear(Point2D(0, 0), Point2D(8, 0), 0.38)
    assert m.line_clear(Point2D(0, 4.7), Point2D(0, 2.0), 0.38)   # squeezed beside it, leaving it


def _world(obstacles: list[dict[str, object]], goal: tuple[float, float], start: tuple[float, float] = (0.0, 0.0),
           reachable: bool = True) -> World:
    return world_from_dict({
        "name": "t", "reachable": reachable,
        "start": {"x_m": start[0], "y_m": start[1], "yaw_deg": 0.0}, "goal": {"x_m": goal[0], "y_m": goal[1]},
        "boundary": {"points": [[-10.0, -15.0], [40.0, -15.0], [40.0, 15.0], [-10.0, 15.0]]},
        "obstacles": obstacles})


def _box(x0: float, x1: float, y0: float, y1: float) -> dict[str, object]:
    return {"kind": "polygon", "points": [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]}


def test_circling_an_island_that_does_not_hold_the_goal_is_never_a_proof(lidar_config: RoverConfig) -> None:
    # a small island right in front, a wall beyond it with the way round at its end: the old
    # circuit rule gave up after going round the island
    w = _world([_box(8.0, 10.0, -1.0, 1.0), _box(13.0, 13.4, -12.0, 6.0)], goal=(20.0, 0.0))
    for name in ("iba", "iba-nomem"):
        r = run_episode(w, name, lidar_config, record=False)
        assert r.outcome == "reached", (name, r.note)


def test_only_an_enclosure_proves_unreachable(lidar_config: RoverConfig) -> None:
    walls = [_box(14.0, 14.4, -3.0, 3.0), _box(19.6, 20.0, -3.0, 3.0), _box(14.0, 20.0, -3.0, -2.6),
             _box(14.0, 20.0, 2.6, 3.0)]
    boxed_goal = _world(walls, goal=(17.0, 0.0), reachable=False)
    boxed_rover = _world(walls, goal=(0.0, 0.0), start=(17.0, 0.0), reachable=False)
    for w, says in ((boxed_goal, "encloses the goal"), (boxed_rover, "encloses the rover")):
        for name in ("iba", "iba-nomem"):
            r = run_episode(w, name, lidar_config, record=False)
            # iba's memory may prove it first, from the walls it has seen (the next test)
            assert r.outcome == "unreachable" and (says in r.note or
                                                   (name == "iba" and WALLS_CLOSE in r.note)), (name, r.note)


WALLS_CLOSE = "close every way to the goal"


def test_walls_seen_end_to_end_prove_a_cut_off_goal_and_a_door_one_body_wide_does_not(
        lidar_config: RoverConfig, ardupilot8_config: RoverConfig) -> None:
    """A wall across the whole field, posts in front of it: no circuit of one boundary closes
    (the follower hops between posts and wall), but the memory has seen the wall end to end."""
    posts = [_box(9.0, 9.6, y, y + 0.6) for y in (-9.0, -3.0, 3.0, 9.0)]
    cut = _world([_box(13.0, 13.4, -15.0, 15.0), *posts], goal=(20.0, 0.0), reachable=False)
    r = run_episode(cut, "iba", lidar_config, record=False)
    assert r.outcome == "unreachable" and WALLS_CLOSE in r.note, r.note
    # a door of 1.0 m (the body is 0.6 m wide) is a way, however narrow it looked from afar
    # (0.8 m is reported unreachable by the circuit rule, before and after this proof: 216 m)
    door = _world([_box(13.0, 13.4, -15.0, 5.0), _box(13.0, 13.4, 6.0, 15.0), *posts], goal=(20.0, 0.0))
    r = run_episode(door, "iba", lidar_config, record=False)
    assert r.outcome == "reached", r.note
    # wide sectors spread a return over 45 degrees of arc: never a proof from their memory
    r = run_episode(cut, "iba", ardupilot8_config, record=False)
    assert WALLS_CLOSE not in r.note, r.note


def test_a_known_way_round_a_corner_is_driven_even_where_its_shortcut_is_too_tight(
        lidar_config: RoverConfig) -> None:
    """Found by the property test: the way runs round a small block's corner at the minimum
    margin, the straight line to its far point grazes the corner, drive() (which keeps more)
    stopped there, and every stall led back round the block: a timeout at 523 s."""
    w = _world([_box(9.71, 13.51, -4.0, 4.0), _box(3.26, 5.74, -0.74, 0.74), _box(6.75, 10.35, -3.37, -0.47),
                _box(7.40, 11.40, -5.19, 1.56)], goal=(17.73, 0.0))
    r = run_episode(w, "iba", lidar_config, record=False)
    assert r.outcome == "reached" and r.path_length_m < 45.0, (r.outcome, r.path_length_m, r.note)



def test_only_returns_where_the_beam_is_narrow_lead_as_walls_for_a_proof() -> None:
    """A 5-degree beam counts toward ``walls`` out to 2.5 m, a 10-degree one to 1.25 m; the
    direct returns lead the hits so that ``sense(direct=...)`` scores exactly them."""
    bearings = np.radians(np.arange(0.0, 360.0, 20.0))
    fov = np.where(np.arange(len(bearings)) % 2 == 0, math.radians(5.0), math.radians(10.0))
    # a spiral wall, 1.0 to 2.7 m, seen by beams 20 degrees apart: their cones do not meet, so no
    # beam is another's neighbour (no depth edge even at beam 0 after 17's 2.7 m) and every return
    # stays on its centre line
    ranges = 1.0 + 0.1 * np.arange(len(bearings), dtype=np.float64)
    scan = RangeScan.from_sequences(bearings, fov, ranges, np.full(len(bearings), 0.1), np.full(len(bearings), 12.0))
    obs = Observation(0.0, Pose2D(0.0, 0.0, 0.0), scan)
    x, y, close = narrow_hits(Ring(obs))
    r, f = np.hypot(x, y), fov
    assert len(r) == len(bearings)
    assert np.allclose(np.remainder(np.arctan2(y, x), math.tau), bearings)
    assert all(c == (rr * math.tan(0.5 * ff) <= 0.11) for rr, ff, c in zip(r, f, close, strict=True))
    five, ten = f < math.radians(7.0), f > math.radians(7.0)
    assert close[five].any() and not close[five].all() and close[ten].any() and not close[ten].all()
    assert r[five][close[five]].max() <= 2.52 and r[ten][close[ten]].max() <= 1.26
    view = RangeView(PlannerParams())
    view.update(obs)
    hx, hy, *_, direct = sensed_points(view, obs, 0.6)
    assert direct == int(close.sum())
    assert np.all(np.hypot(hx[:direct], hy[:direct]) * math.tan(math.radians(2.5)) <= 0.11 + 1e-9)


def _scan_of(world: World, pose: Pose2D, config: RoverConfig) -> Observation:
    return Observation(0.0, pose, RangeSimulator(config.sensors).scan(world.solids, pose))


def test_a_wall_seen_at_a_grazing_angle_is_kept_and_no_return_lands_in_a_door(lidar_config: RoverConfig) -> None:
    """Along a wall seen at a grazing angle every return is a step nearer than the next beam's:
    each is on the near side of a depth edge. Such returns used to be dropped, which left the
    wall's far part out of the memory (the known way then ran through it). Kept, each at its
    cone's edge on the near side, they lie on the wall; and at a door's jamb that edge is the
    jamb's side, so no return is ever placed in the door."""
    half = 0.7
    w = _world([_box(2.0, 2.2, -15.0, -half), _box(2.0, 2.2, half, 15.0)], goal=(20.0, 0.0))
    for pose in (Pose2D(0.0, 3.0, 0.0), Pose2D(0.5, -2.0, 0.7), Pose2D(1.0, 0.0, 0.0)):
        obs = _scan_of(w, pose, lidar_config)
        x, y, _ = narrow_hits(Ring(obs))
        on_wall = (x > 1.9) & (x < 2.3)
        assert not np.any(on_wall & (np.abs(y) < half - 0.02)), (pose, y[on_wall & (np.abs(y) < half)])
        # more than 6 m along the wall each beam hits it 0.5 m or more beyond its neighbour:
        # (nearly) every return of a beam looking along the wall is there, on the wall's face
        r = np.asarray(obs.scan.range_m)
        along = np.isfinite(r) & (r > 6.0) & (np.abs(np.sin(np.asarray(obs.scan.bearing_rad) + pose.yaw_rad)) > 0.9)
        far_along = on_wall & (np.abs(y - pose.y_m) > 6.0)
        assert far_along.sum() >= 0.8 * np.count_nonzero(along), (pose, far_along.sum(), np.count_nonzero(along))
        assert np.all(np.abs(x[far_along] - 2.0) < 0.05), x[far_along]


def test_the_side_of_the_known_way_is_judged_from_the_bearing_given() -> None:
    """The way round a wall's short (east, +y) end turns clockwise off the goal line, so from
    the goal's bearing it says RIGHT_TURN (the follower's clockwise sweep); from a bearing east
    of the way's (a jamb the follower will keep there) the same way is anticlockwise: LEFT_TURN."""
    m = ObstacleMemory(Point2D(0, 0), Point2D(20, 0))
    ys = np.arange(-6.0, 2.0, 0.05)
    for k in range(2):
        m.sense(float(k), np.full(len(ys), 5.0), ys, np.zeros(0), np.zeros(0))
    route = m.plan(2.0, Point2D(20, 0), Point2D(0, 0), 0.3, 0.08, 0.45)
    assert route is not None
    way = Point2D(0, 0).bearing_to(route.waypoint(Point2D(0, 0), 3.0) or Point2D(0, 0))
    assert 0.0 < way < math.radians(60.0)
    assert side_of_route(route, Point2D(0, 0), 0.0) == RIGHT_TURN
    assert side_of_route(route, Point2D(0, 0), way + math.radians(30.0)) == LEFT_TURN


def test_an_edge_beam_goes_to_its_cone_s_edge_away_from_the_jump_and_proves_nothing() -> None:
    """A contiguous ring of 5-degree beams: a wall 2 m off on one side and nothing on the other.
    The beam beside the jump to "nothing" goes to its cone's edge on the wall's side; a beam seen
    past a nearer post goes to its edge away from the post; neither counts toward a proof."""
    bearings = np.radians(np.arange(0.0, 360.0, 5.0))
    fov = np.full(len(bearings), math.radians(5.0))
    ranges = np.full(len(bearings), np.inf)
    ranges[:10] = 2.0 / np.cos(bearings[:10] - bearings[4])     # a flat wall facing beam 4
    ranges[12], ranges[13] = 1.0, 2.2                             # a post (12), a surface past it (13)
    ranges[14] = 2.25
    scan = RangeScan.from_sequences(bearings, fov, ranges, np.full(len(bearings), 0.1), np.full(len(bearings), 12.0))
    ring = Ring(Observation(0.0, Pose2D(0.0, 0.0, 0.0), scan))
    angle = np.remainder(np.arctan2(ring.y, ring.x), math.tau)
    assert angle[9] == pytest.approx(bearings[9] - 0.5 * fov[9])    # beside the jump to nothing at 10
    assert angle[13] == pytest.approx(bearings[13] + 0.5 * fov[13])  # past the post at 12
    assert not ring.placed[12]                                        # far neighbours both sides
    *_, close = narrow_hits(ring)
    assert ring.shifted[9] and ring.shifted[13]
    kept = np.flatnonzero(ring.placed)
    assert not close[list(kept).index(9)] and not close[list(kept).index(13)]


@pytest.mark.parametrize(("five", "moved"), [
    ((5.0, 1.0, 3.0, 3.5, 5.0), 0.0),             # past the post at 1, the surface recedes: centre line
    ((5.0, 1.0, 3.0, 3.1, 5.0), 0.5),             # past the post at 1: away from it
    ((2.0, 2.1, 2.2, 2.3, 2.4), -0.5),            # one oblique surface: toward the nearer side
    ((2.0, 2.0, 2.3, 2.3, 2.6), 0.5),             # level with the next to the mm: toward it
    ((2.0, math.nan, 2.2, 2.3, math.nan), 0.0),   # a dropout beside it is no slope
])
def test_the_middle_beam_of_five_is_placed_by_its_neighbours(five: tuple[float, ...], moved: float) -> None:
    """Beam 2 of five 5-degree beams (bearings 0-20 degrees; the rest of the ring sees nothing,
    beyond the ends' neighbours): where its return goes, in fractions of its cone off its centre."""
    bearings = np.radians(np.arange(0.0, 25.0, 5.0))
    fov = np.full(5, math.radians(5.0))
    scan = RangeScan.from_sequences(bearings, fov, np.array(five), np.full(5, 0.1), np.full(5, 12.0))
    ring = Ring(Observation(0.0, Pose2D(0.0, 0.0, 0.0), scan))
    assert math.atan2(ring.y[2], ring.x[2]) == pytest.approx(bearings[2] + moved * fov[2])


def test_a_door_seen_from_afar_past_its_near_jamb_keeps_its_returns_out(lidar_config: RoverConfig) -> None:
    """`rooms`' door (x 9.0-10.5 in the wall y 11.85-12.15) seen from 8 m off along y = 20: a
    beam past the near jamb hits the far jamb's end face. On its centre line (as before) its
    point lay in the door; moved toward its nearer neighbour (the near jamb, another surface) as
    on one oblique wall, it closed the door (rooms: round a room, 102.6 m for 53.3 m). It goes to
    its cone's edge away from the near jamb: on the far one."""
    w = world_from_dict({
        "name": "door", "reachable": True, "start": {"x_m": 3.0, "y_m": 20.0, "yaw_deg": 0.0},
        "goal": {"x_m": 27.0, "y_m": 20.0},
        "boundary": {"points": [[0.0, 0.0], [30.0, 0.0], [30.0, 24.0], [0.0, 24.0]]},
        "obstacles": [_box(0.0, 9.0, 11.85, 12.15), _box(10.5, 22.0, 11.85, 12.15), _box(14.85, 15.15, 12.15, 24.0)]})
    for x in np.arange(3.0, 13.5, 0.1):
        ring = Ring(_scan_of(w, Pose2D(float(x), 20.0, 0.0), lidar_config))
        inside = ring.placed & (ring.x > 9.1) & (ring.x < 10.4) & (ring.y > 11.8) & (ring.y < 12.2)
        assert not inside.any(), (x, ring.x[inside], ring.y[inside])


def test_met_at_a_door_s_jamb_with_the_goal_past_the_other_the_rover_goes_through(
        lidar_config: RoverConfig) -> None:
    """The side the known way gives is judged from the wall the follower will keep (the nearest
    point toward the goal), not from the goal line. A rover that met a door's near jamb with the
    goal beyond the far one was told "clockwise of the goal line", which from that jamb is away
    from the door: it went round the building (a fresh room world, 120 m for 18 m; here 81-92 m
    in three of these six runs). The door (1.47 m) is narrower than the follow corridor (1.5 m)."""
    half = 0.735
    walls = [_box(4.5, 4.7, -15.0, -half), _box(4.5, 4.7, half, 15.0)]
    for y0 in (2.0, 2.7, 3.5):
        for goal in ((15.4, -7.6), (12.0, -6.0)):
            r = run_episode(_world(walls, goal=goal, start=(0.0, y0)), "iba", lidar_config, record=False)
            straight = math.hypot(4.6, y0) + math.hypot(goal[0] - 4.6, goal[1])
            assert r.outcome == "reached" and r.path_length_m < 1.15 * straight, (y0, goal, r.path_length_m)


def test_a_shortcut_across_the_way_s_bend_keeps_the_way_s_own_berth_of_the_corner() -> None:
    """Round a wall's end the way keeps (nearly) the follow margin; the waypoint the rover steers
    at, the farthest one it sees straight, may cut across the bend but never nearer the wall's end
    than the way itself passes it, within half a cell's diagonal. Without that rule (keep_m 0)
    the same shortcuts shave it to the blocked margin's edge."""
    m = ObstacleMemory(Point2D(0, 0), Point2D(20, 0))
    ys = np.arange(-6.0, 2.0, 0.05)
    for k in range(2):
        m.sense(float(k), np.full(len(ys), 10.0), ys, np.zeros(0), np.zeros(0))
    route = m.plan(2.0, Point2D(20, 0), Point2D(0, 0), 0.3, 0.08, 0.45)
    assert route is not None and route.keep_m == pytest.approx(0.3 + 0.45)
    path = route.path(Point2D(0, 0), max_cells=400)
    wall_pts = np.column_stack((np.full(len(ys), 10.0), ys))

    def nearest_m(a: Point2D, b: Point2D) -> float:
        ab = np.array([b.x_m - a.x_m, b.y_m - a.y_m])
        t = np.clip((wall_pts - [a.x_m, a.y_m]) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        return float(np.hypot(*(wall_pts - ([a.x_m, a.y_m] + t[:, None] * ab)).T).min())

    bend = [s for s in path if 7.0 < s.x_m < 10.5]
    own = min(nearest_m(s, s) for s in path if 7.0 < s.x_m < 12.5)
    cut = min(nearest_m(s, route.waypoint(s, 2.0) or s) for s in bend)
    assert cut >= own - CELL_M * math.sqrt(0.5), (cut, own)
    route.keep_m = 0.0
    shaved = min(nearest_m(s, route.waypoint(s, 2.0) or s) for s in bend)
    assert shaved < own - CELL_M * math.sqrt(0.5), (shaved, own)


def test_a_pocket_seen_from_afar_is_driven_round_not_into(lidar_config: RoverConfig) -> None:
    """memory_lookahead_m (off by default): the lidar puts the back of a U open toward the rover
    in the memory from 12 m off; with the look-ahead the known way round a leg is taken once the
    line to the goal is blocked within 8 m, instead of at the meet deep inside the pocket."""
    w = _world([_box(9.0, 17.4, 3.5, 3.9), _box(9.0, 17.4, -3.9, -3.5), _box(17.0, 17.4, -3.5, 3.5)],
               goal=(28.0, 1.0))

    def deepest_m(r: EpisodeResult) -> float:
        return max(t.x_m for t in r.trajectory if abs(t.y_m) < 3.5 and t.x_m < 17.0)

    ahead = run_episode(w, "iba", lidar_config, params={"memory_lookahead_m": 8.0})
    at_meet = run_episode(w, "iba", lidar_config)
    assert ahead.outcome == at_meet.outcome == "reached", (ahead.note, at_meet.note)
    assert deepest_m(at_meet) > 15.0, deepest_m(at_meet)
    assert deepest_m(ahead) < 11.0, deepest_m(ahead)   # the mouth is at 9 m
    assert ahead.path_length_m < at_meet.path_length_m - 5.0, (ahead.path_length_m, at_meet.path_length_m)
    assert ahead.min_clearance_m > 0.0
