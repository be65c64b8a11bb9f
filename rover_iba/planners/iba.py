"""The Intelligent Bug Algorithm (IBA): Zohaib, Pasha, Javaid and Iqbal, "Intelligent Bug
Algorithm (IBA): A Novel Strategy to Navigate Mobile Robots Autonomously", IMTIC 2013
(arXiv:1312.4552); text in shared/paper/iba-paper.txt.

The paper's rules (section 3, Fig. 1):
1. Move to goal along a reference path until an obstacle is sensed.
2. Follow the obstacle's edge.
3. Leave as soon as the sensors see an obstacle-free path toward the goal; do not wait for the
   point nearest the goal (DistBug's leave point).
4. Choose the following direction from what the sensors see ("bidirectional mechanism").

``paper_rules=True`` (planner name ``iba-paper``) runs exactly these rules: one reading decides,
dropouts are not bridged, the follower hugs the wall at the minimum margin (the paper's robot is a
point), and there is no termination rule beyond them.

``paper_rules=False`` (``iba``) keeps the rules and fixes the limits the paper lists:
* robot size: every free-path test is a corridor as wide as the body plus a margin, and the
  follower keeps a preferred clearance (:mod:`rover_iba.planners.boundary`);
* sensor noise: a missing reading keeps its last value briefly, and a leave decision must hold on
  two consecutive scans;
* adjacent obstacles: the follower steers by every point it sees, so a neighbour is skirted too;
* U-, H-shaped and spiral obstacles: a leave must promise progress (DistBug's d - F <= d_min -
  Step test, which restores the Bug family's convergence proof), and a full circuit of the
  obstacle, or walls seen that leave no way to the goal (:meth:`IntelligentBug.memory_proof`),
  reports the goal unreachable.

Bidirectional mechanism, as implemented here: at the meet point the robot looks both ways along
the obstacle from the goal direction, finds the first free heading on each side and the obstacle
edge there, and turns toward the side whose edge promises the shorter way d(X,E) + d(E,T), the
same heuristic TangentBug uses for its endpoints.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from rover_iba.geometry import Solids, point_in_polygon, points_clearance, polygon_signed_area
from rover_iba.planners.base import PlannerParams
from rover_iba.planners.boundary import LoopWatch, RangeView, drive, nearest_toward, wide_heading
from rover_iba.planners.bug_core import LEFT_TURN, RIGHT_TURN, BugCore, Mode
from rover_iba.planners.doorway import (
    DOOR_ARRIVE_M,
    DOOR_BLOCKED_M,
    DOOR_PROGRESS_M,
    DOOR_STALL_S,
    DOOR_THROUGH_M,
    Doorway,
    find_doorway,
)
from rover_iba.planners.memory import CELL_M, HIT_WIDE, OCCUPIED, UNREACHED, ObstacleMemory, Route
from rover_iba.types import FloatArray, Observation, PlanStatus, Point2D, Pose2D, VelocityCommand, wrap_angle

SIDE_SWEEP_STEP_RAD = math.radians(5.0)
EDGE_CLEAR_M = 2.0       # a heading counts as passing the obstacle's edge when this much is free
FREE_PATH_EXTRA_M = 1.0  # "free toward the goal": this much beyond the meet distance is seen clear
LEAVE_LOOK_M = 6.0       # a leave must not aim at a remembered obstacle this close
ROUTE_CHECK_M = 3.0      # a new obstacle this far along the known way means planning again
ROUTE_PROGRESS_M = 0.3   # down the known way: less than this in ROUTE_STALL_S is a stall
ROUTE_STALL_S = 12.0
ROUTE_BLOCK_M = 1.5      # a stall marks this much of the way ahead as impassable
ROUTE_STALLS_IN_PLACE = 3   # then the boundary in front is followed instead
ROUTE_BLOCKED_MPS = 0.05    # slower than this and not turning toward the way's far point...
ROUTE_BLOCKED_RADPS = 0.1
ROUTE_NEAR_M = 0.6          # ...it steers at the way's point this far on instead
PROOF_BESIDE_M = 0.11       # returns whose beam is at most twice this wide there (a 5-degree
                            # beam within 2.5 m) alone build the walls of a proof
PROOF_EVERY_M = 5.0         # while following, the memory is asked for a proof this often
FREE_SHARE = 0.7         # a reading vouches for free space over this share of its range...
FREE_TOLERANCE_M = 0.15  # ...less this (a wide sector: its whole cone, less this or 6 %)
FREE_SPREAD_RAD = math.radians(4.0)
FREE_FROM_M = 0.1
EDGE_JUMP_M = 0.5        # a neighbour this much farther makes a beam an edge beam
PAST_RECEDE_M = 0.2      # seen past an edge, a surface receding more than this stays on the edge's side
RANGE_TIE_M = 1e-3       # neighbours' ranges level to this: a corner on their cones' shared edge
NEIGHBOUR_SLACK_RAD = math.radians(1.0)   # two beams' cones meet if this close
MIN_CIRCUIT_AREA_M2 = 0.5
TRACK_SPACING_M = 0.5    # the rover's own track, a point this often...
TRACK_MAX = 20_000       # ...this many (10 km); then every other one goes (record_track)
TRACK_CROSSED_M = 1.5    # been this far on a circuit's wall side: it came through where the circuit passed by
CIRCUIT_SLACK_M = 1.0
EXIT_ARRIVE_M = 0.4      # a circuit's point nearest the goal counts as reached this close...
EXIT_PASSING_M = 1.0     # ...or passed, once it came this close and then drew away...
EXIT_RECEDE_M = 0.05     # ...by this much beyond its closest approach
EXIT_FREE_EXTRA_M = 0.3  # and leaves there if this much beyond the meet distance is free
STUCK_TRIED_M = 2.0      # a place stuck at this close to one tried before ends the run...
STUCK_RETRIES = 3        # ...and so does any after this many tries in a run
EXIT_TRIED_M = 1.0       # a point this close to one tried before is not tried again
EXIT_REASON = "at the circuit's point nearest the goal"
DOOR_REASON = "a doorway toward the goal"
REMEET_M = 1.5           # met again within this much travel of a leave: the same side as before...
AWAY_FROM_WALL_RAD = math.radians(10.0)   # ...unless the goal lies farther off the other side


def choose_side_by_edges(core: BugCore, obs: Observation, default: int) -> int:
    """The side whose visible obstacle edge gives the shorter way to the goal.

    All candidate headings on both sides are tested in one vectorised corridor query (the
    corridor length EDGE_CLEAR_M is within the near range); only the first passing heading of
    each side is checked against what the sensors actually vouch for.
    """
    here = obs.pose.point
    goal_bearing = here.bearing_to(core.goal)
    width = core.follower.w_follow
    k = np.arange(1, int(math.pi / SIDE_SWEEP_STEP_RAD), dtype=np.float64)
    best: tuple[float, int] | None = None
    for side in (RIGHT_TURN, LEFT_TURN):
        # RIGHT_TURN passes the obstacle on the robot's right-hand side: clockwise headings.
        headings: FloatArray = goal_bearing + side * k * SIDE_SWEEP_STEP_RAD
        free = core.view.free_distance(headings, width)[0]
        for i in np.nonzero(free >= EDGE_CLEAR_M)[0]:
            if core.view.known_free_m(float(headings[i])) < EDGE_CLEAR_M:
                continue
            edge_heading = float(headings[i - 1]) if i > 0 else goal_bearing
            edge_range = min(float(free[i - 1]) if i > 0 else 0.0, EDGE_CLEAR_M) + width
            edge = Point2D(here.x_m + edge_range * math.cos(edge_heading),
                           here.y_m + edge_range * math.sin(edge_heading))
            cost = edge_range + edge.distance_to(core.goal)
            if best is None or cost < best[0] - 1e-6:
                best = (cost, side)
            break
    return default if best is None else best[1]


class IntelligentBug(BugCore):
    name = "iba"

    def __init__(self, params: PlannerParams, paper_rules: bool = False, memory: bool = True) -> None:
        self.paper_rules = paper_rules
        super().__init__(params, params.min_margin_m + 0.1 if paper_rules else None,
                         hold_readings=not paper_rules)
        self.use_memory = memory and params.memory and not paper_rules
        self.widen_passes = not paper_rules
        if paper_rules:
            self.name = "iba-paper"
            self.standstill_s = math.inf
        elif not self.use_memory:
            self.name = "iba-nomem"

    def reset(self, start: Pose2D, goal: Point2D) -> None:
        super().reset(start, goal)
        p = self.params
        self.memory = ObstacleMemory(start.point, goal, max_age_s=p.memory_age_s) if self.use_memory else None
        self.route: Route | None = None
        self._looked_at = -1   # the memory's version when the line ahead was last checked
        self.route_stalls = 0
        self._route_best = (math.inf, 0.0)
        self._route_stall_at: tuple[Point2D, int] | None = None
        self.circuits = 0
        self._proof: str | None = None
        self._proof_checked_m = 0.0
        self._t = 0.0
        # back where it has been, heading the same way, whatever the mode: the Bug rules are
        # cycling (leaving and meeting the same walls of a room): the memory decides instead
        self.revisits = LoopWatch(self.params)
        self.revisits.start(start.point)
        self._at = start.point
        self._left: tuple[int, float, float] | None = None   # side followed, travel and yaw at the last leave
        self._exit: CircuitExit | None = None   # Bug1's leave point after a circuit that proved nothing
        self._exits: list[Point2D] = []         # every such point tried, each once
        self._stuck_at: list[Point2D] = []      # where the stall rule would have ended the run
        self._track: list[tuple[float, float]] = [(start.x_m, start.y_m)]   # where the rover has been
        self._door_seen: Doorway | None = None   # the doorway the leave test found this step
        # the one being driven through: until this travel, its least distance so far and since when
        self._door: tuple[Doorway, float, float, float] | None = None

    # ------------------------------------------------------------------ memory
    def on_sensed(self, obs: Observation) -> None:
        self._t = obs.t_s
        self.record_track(obs.pose.point)
        if self.memory is not None:
            hx, hy, wx, wy, fx, fy, direct = sensed_points(self.view, obs, 2.0 * self.params.radius_m)
            self.memory.sense(obs.t_s, hx, hy, fx, fy, direct=direct)
            if len(wx):
                self.memory.sense(obs.t_s, wx, wy, wx[:0], wy[:0], gain=HIT_WIDE)
            here = obs.pose.point
            moved, self._at = here.distance_to(self._at), here
            if self.revisits.update(here, obs.pose.yaw_rad, moved) and self.params.memory_loop \
                    and self.mode is not Mode.ROUTE and self.mode is not Mode.DONE:
                # one boundary followed all the way round is the follower's own circuit, which
                # may prove something (circuit_proof); a cycle through several is only a cycle
                following = self.mode in (Mode.FOLLOW_LEFT, Mode.FOLLOW_RIGHT)
                if not (following and self.follow_travel_m >= self.revisits.circuit_m - CIRCUIT_SLACK_M):
                    self.revisits.start(here)
                    self.take_route(obs, "back where it had been")

    def plan(self, obs: Observation, at_least: int = OCCUPIED, relaxed: bool = False) -> Route | None:
        assert self.memory is not None
        p = self.params
        return self.memory.plan(obs.t_s, self.goal, obs.pose.point, p.radius_m, 0.0 if relaxed else p.min_margin_m,
                                p.follow_margin_m, at_least)

    def memory_line_clear(self, here: Point2D, toward: Point2D, length_m: float) -> bool:
        """No remembered obstacle within the body's margin along ``length_m`` toward a point."""
        if self.memory is None or (self.route is None and not self.params.memory_leave):
            return True
        d = here.distance_to(toward)
        end = toward if d <= length_m else Point2D(here.x_m + (toward.x_m - here.x_m) * length_m / d,
                                                   here.y_m + (toward.y_m - here.y_m) * length_m / d)
        return self.memory.line_clear(here, end, self.params.radius_m + self.params.min_margin_m, self._t)

    # ------------------------------------------------------------------ decisions
    def choose_side(self, obs: Observation, d_goal: float) -> int:
        if not self.paper_rules and self._left is not None and self.travel_m - self._left[1] <= REMEET_M \
                and self._goal_on_followed_side(obs):
            # Met again right after leaving (the corner the leave aimed past, a wall seen late):
            # the same obstacle, the same way round. Choosing afresh there flipped the side on
            # ArduPilot's SITL (paper, 8 sectors: round block A's north corner, then back round
            # its far side: 74-95 m against 62 m offline), the leave and the meet chattering.
            return self._left[0]
        if self.memory is not None and self.params.memory_side_choice:
            # with the body's margin the smeared arcs of wide sectors can close every way (spiral,
            # 8 sectors, at the inner wall): without it the plan still says which way round
            route = self.plan(obs) or self.plan(obs, relaxed=True)
            if route is not None:
                # judged from where the follower's sweep starts: the nearest point toward the
                # goal, not the goal line. Met at a door's jamb with the goal past the other
                # jamb, the way through the door lies clockwise of the goal line but
                # anticlockwise of the jamb the follower keeps: judged from the goal line the
                # follower turned away from the door and went round the building (a fresh
                # room world: 120 m where the door gives 18 m)
                goal_rad = obs.pose.point.bearing_to(self.goal)
                j = nearest_toward(self.view, goal_rad)
                side = side_of_route(route, obs.pose.point,
                                     goal_rad if j is None else float(self.view.nbearing[j]))
                if side is not None:
                    return side
        return choose_side_by_edges(self, obs, LEFT_TURN)

    def confirm_steps(self) -> int:
        # a doorway seen from a follower turning on the spot is in view for a step or two: the
        # drive through it checks the way at every step instead (_through_door)
        return 1 if self.paper_rules or self._door_seen is not None else self.params.leave_confirm_steps

    def on_leave(self, here: Point2D, reason: str) -> None:
        # after Bug1's leave the next meet is another obstacle (the circuit's is behind): its
        # side is chosen afresh, not kept as for a corner met again right after a leave; so
        # after a doorway (beyond it, the wall met is the next room's)
        self._left = None if reason in (EXIT_REASON, DOOR_REASON) else (self.follower.side, self.travel_m, self._yaw)
        self._exit = None
        if reason == DOOR_REASON and self._door_seen is not None:
            self._door = (self._door_seen, self.travel_m + 2.0 * DOOR_THROUGH_M, math.inf, self._t)

    def on_follow_start(self, here: Point2D) -> None:
        self._exit = None   # a new obstacle: a leave point on the last one's circuit is void
        self._door = None   # (met while driving through a doorway: that drive is over)

    def _goal_on_followed_side(self, obs: Observation) -> bool:
        """Could what blocks the way now be the followed wall's obstacle (its corner)? Yes while
        the rover has moved less since the leave than the distance it kept from that wall, or
        where the goal, seen from here, is not clearly away from the wall's side of the heading
        at the leave (more than 10 degrees off it on the other side). A rover that turned away
        from the wall to head for the goal meets something else: in spiral with the 8 sectors,
        leaving the corridor's outer wall for the goal, it met the inner wall and kept the outer
        wall's side there, which led back out of the spiral (docs/planners.md)."""
        assert self._left is not None
        side, left_at_m, yaw = self._left
        if self.travel_m - left_at_m < self.follower.w_follow:
            return True   # still about as near the wall as it kept: that wall, leave and meet chattering
        # the follower turns away from its wall by +side (heading = wall bearing + side * k * step),
        # so the wall lies toward -side of the heading
        turn = wrap_angle(obs.pose.point.bearing_to(self.goal) - yaw)
        return turn * side <= AWAY_FROM_WALL_RAD

    def _exit_leave(self, exit_: CircuitExit, obs: Observation, d_goal: float) -> str | None:
        """Bug1's leave once at its point: the reason (until the leave is confirmed), or ""
        while the point holds the rover back; None before the point, when IBA's rules decide."""
        if not exit_.arrived(obs.pose.point):
            if self.travel_m > exit_.until_m:
                self._exit = None
            return None
        free = self.goal_free_m(d_goal)
        if free >= min(d_goal, self.params.meet_distance_m + EXIT_FREE_EXTRA_M):
            return EXIT_REASON
        if free < self.params.meet_distance_m:
            # something blocks the way toward the goal right there (a wall beside the island,
            # closer than the meet distance): meet it, as Bug1 meets the next obstacle on its
            # way; the follower's sweep starts from the goal's bearing, so from that obstacle
            self._exit = None
            self.meet_obstacle(obs, d_goal)
        return ""   # (in between: the next scans decide, until the travel runs out)

    def leave_reason(self, obs: Observation, d_goal: float) -> str:
        self._door_seen = None
        exiting = self._exit is not None   # (_leave_reason may end Bug1's leave and meet: not then either)
        reason = self._leave_reason(obs, d_goal)
        if reason or not self.params.doorway_leave or self.paper_rules or exiting \
                or self.view.car is not None or not self.view.any_wide:
            return reason
        # (not while Bug1's leave point holds the rover back, nor for a car: its turning arcs,
        # nor with narrow beams only: a lidar sees the doorway open along the goal's bearing,
        # and with it the leave cost two of 14 fresh proofs and shortened no path).
        # No memory line check: the whole way to the point beyond is in view now, seen free,
        # and the memory's arcs of 8 sectors close a doorway the view's carving has opened
        # (the follower turns away from its wall by +side: toward it is -side)
        self._door_seen, _ = find_doorway(self.view, self.params, obs.pose.point, self.goal, self.d_min_m,
                                          obs.pose.yaw_rad, -self.follower.side)
        return "" if self._door_seen is None else DOOR_REASON

    def _leave_reason(self, obs: Observation, d_goal: float) -> str:
        if self._exit is not None:
            reason = self._exit_leave(self._exit, obs, d_goal)
            if reason is not None:
                return reason
        if self.goal_visible(d_goal):
            if self.memory is not None and self.params.memory_leave and \
                    not self.memory_line_clear(obs.pose.point, self.goal, d_goal):
                return ""
            return "goal visible"
        free = self.goal_free_m(d_goal)
        if free < min(d_goal, self.params.meet_distance_m + FREE_PATH_EXTRA_M):
            return ""
        if self.paper_rules:
            return "free path toward the goal"
        if self.memory is not None and self.params.memory_leave and \
                not self.memory_line_clear(obs.pose.point, self.goal, LEAVE_LOOK_M):
            return ""   # toward a wall seen before, out of view now
        # The progress guard: closer than where this obstacle was met, or DistBug's promise.
        step = self.params.progress_step_m
        if (d_goal < self.hit_dist_m - step
                or self.progress_if_leaving(d_goal) <= self.d_min_m - step):
            return "free path toward the goal"
        return ""

    def on_circuit(self, obs: Observation, d_goal: float) -> VelocityCommand | None:
        if self.paper_rules:
            return None  # the paper has no such rule: keep following (the run may time out)
        self.circuits += 1
        proof = self.circuit_proof(obs)
        if proof is not None:
            return self.finish(PlanStatus.UNREACHABLE, proof)
        # an island to get round, or a room with the goal in it: never a proof
        if self.memory is not None and self.params.memory_loop and self.take_route(obs, "circled an obstacle"):
            return None
        if self._exit is None:
            # no known way (or no memory: iba-nomem too): Bug1's rule. Go on round to the
            # circuit's point nearest the goal (the shorter way) and leave there toward the goal
            # whatever the progress guard and the memory's line check say. An
            # island circled with the goal beyond a wall behind it (a fresh room world: the leave
            # guard saw no progress toward that wall from anywhere on the island) is left for the
            # wall, whose room the follower can then prove closed, instead of circled for ever
            exit_ = CircuitExit.of(self.loop, obs.pose.point, self.goal, self.travel_m)
            if exit_ is not None and all(exit_.point.distance_to(q) > EXIT_TRIED_M for q in self._exits):
                self._exit = exit_
                self._exits.append(exit_.point)
                side = self.follower.side * exit_.side
                self.begin_follow(side, self.follower.wall_bearing, obs.pose.point, new_obstacle=False)
                return None
        # circled again without leaving there, or that point was tried: go round the other way
        # from here, Bug2's classic escape
        self._exit = None
        self.begin_follow(-self.follower.side, self.follower.wall_bearing, obs.pose.point, new_obstacle=False)
        return None

    def circuit_proof(self, obs: Observation) -> str | None:
        """The unreachable verdict a closed circuit proves about the world, if any.

        The circuit is the path the follower traced round one boundary, keeping it on one side
        (its breadcrumbs since the crumb it closed on). Which way round it went, with the side the
        wall was on, says where the wall is: kept on the left and going round counter-clockwise
        (seen from above) it circled an island, the wall inside the circuit; the other way round,
        it circled the inside of a room, the wall outside. An island proves the goal cut off only
        if the circuit encloses the goal; a room only if it does not. Any other circuit (an
        island with the goal beyond it, a room with the goal in it) proves nothing. With the
        memory, the proof must also be the memory's: if it knows a way through (a door the
        follower would not squeeze through, seen by wide sectors as a wall), that is tried first.
        """
        loop = self.loop.circuit_points()
        if len(loop) < 4:
            return None
        area = polygon_signed_area(loop)     # in (x north, y east): positive = clockwise seen from above
        if abs(area) < MIN_CIRCUIT_AREA_M2:
            return None
        island = (self.follower.side > 0) == (area < 0)
        goal_in = point_in_polygon(self.goal.x_m, self.goal.y_m, loop)
        if island != goal_in:
            return None
        if self.track_crossed(loop, island):
            return None
        if self.memory is not None and self.params.memory_loop and self.plan(obs, relaxed=True) is not None:
            return None
        here = obs.pose.point
        if island:
            return (f"circled the obstacle met at ({self.hit_point.x_m:.1f}, {self.hit_point.y_m:.1f}): "
                    "it encloses the goal")
        return f"circled the inside of a boundary near ({here.x_m:.1f}, {here.y_m:.1f}): it encloses the rover"

    def record_track(self, here: Point2D) -> None:
        """A point of the rover's own track every TRACK_SPACING_M; when TRACK_MAX are kept,
        every other one goes (the whole run stays covered, more coarsely)."""
        last = self._track[-1]
        if math.hypot(here.x_m - last[0], here.y_m - last[1]) < TRACK_SPACING_M:
            return
        if len(self._track) >= TRACK_MAX:
            self._track = self._track[::2]
        self._track.append((here.x_m, here.y_m))

    def track_crossed(self, loop: FloatArray, island: bool) -> bool:
        """The rover's own track has been well on the wall's side of this circuit: inside an
        island's, outside a room's, farther from it than TRACK_CROSSED_M (more than a follower
        keeps from a wall, with a corner cut). Then it came in, or out, through a way the circuit
        passed by (a door that wide sectors at the follower's distance see as wall), and the
        circuit proves nothing, however closed it looked."""
        # the circuit as a solid: an island's inside, or everything outside a room's
        solid = Solids([loop], []) if island else Solids([], [], boundary=loop)
        return bool(np.any(points_clearance(solid, np.asarray(self._track, dtype=np.float64)) < -TRACK_CROSSED_M))

    def on_stall(self, obs: Observation) -> VelocityCommand | None:
        if self.memory is not None and self.params.memory_loop and self.stalls >= 2 and \
                self.take_route(obs, "stalled following"):
            return None   # instead of going round the other way blind: the shortest known way
        return super().on_stall(obs)

    def on_stuck(self, obs: Observation) -> VelocityCommand:
        # (no known way: on_stall asked the memory at this very stall, stalls >= 2, and got none)
        here = obs.pose.point
        if not self.paper_rules and len(self._stuck_at) < STUCK_RETRIES and \
                all(here.distance_to(q) > STUCK_TRIED_M for q in self._stuck_at):
            # stalls are the follower's history, not the world's: a place stalled at is tried
            # once more, round the other way with the stall count afresh, before it ends the run
            # (at most STUCK_RETRIES places a run: every follow limit restarts with a turn round)
            self._stuck_at.append(here)
            self.stalls = 0
            self._exit = None   # as for any turn round: no leave point of the way it came holds
            self.begin_follow(-self.follower.side, self.follower.wall_bearing, here, new_obstacle=False)
            return VelocityCommand(0.0, 0.0, mode=self.mode.value)
        return super().on_stuck(obs)

    def motion_to_goal(self, obs: Observation, d_goal: float) -> VelocityCommand | None:
        if self._door is not None:
            through = self._through_door(obs, d_goal)
            if through is not None:
                return through
        if self._blocked_ahead(obs, d_goal):
            routed = self.route_step(obs, d_goal, 0.0)
            if routed is not None or self.mode is not Mode.MOTION_TO_GOAL:
                return routed
        return super().motion_to_goal(obs, d_goal)

    def _through_door(self, obs: Observation, d_goal: float) -> VelocityCommand | None:
        """After a doorway leave: at the point beyond it, straight, drive() keeping the body
        clear as everywhere (None once there, past the travel allowed for it, or without
        DOOR_PROGRESS_M of progress in DOOR_STALL_S: then IBA's rules from here)."""
        assert self._door is not None
        door, until_m, best_m, since_s = self._door
        here = obs.pose.point
        gap_m = here.distance_to(door.beyond)
        if gap_m < best_m - DOOR_PROGRESS_M:
            best_m, since_s = gap_m, obs.t_s
            self._door = (door, until_m, best_m, since_s)
        heading = here.bearing_to(door.beyond)
        if gap_m <= DOOR_ARRIVE_M or self.travel_m > until_m or obs.t_s - since_s > DOOR_STALL_S or \
                self.view.path_free_m(heading, self.w_goal) < min(gap_m, DOOR_BLOCKED_M):
            self._door = None
            return None
        speed, rate = drive(self.view, self.params, obs.pose.yaw_rad, heading, d_goal)
        return VelocityCommand(speed, rate, mode=Mode.MOTION_TO_GOAL.value)

    def _blocked_ahead(self, obs: Observation, d_goal: float) -> bool:
        """Driving at the goal with the memory showing the line to it blocked within
        ``memory_lookahead_m``: take the known way round now, not at the meet (True if taken)."""
        look = self.params.memory_lookahead_m
        if look <= 0.0 or self.memory is None or self.memory.version == self._looked_at:
            return False
        self._looked_at = self.memory.version
        if self.goal_free_m(d_goal) < min(d_goal, self.params.meet_distance_m):
            return False   # met: the Bug rules decide
        here = obs.pose.point
        if self.memory_line_clear(here, self.goal, min(d_goal, look)):
            return False
        route = self.plan(obs)
        return route is not None and self.take_route(obs, "the way to the goal is blocked ahead", route)

    def take_route(self, obs: Observation, why: str, planned: Route | None = None) -> bool:
        """Follow the shortest known way from now on; False if the memory knows of none. No way
        for the body is no proof (the memory's detail, a door narrowed by the beam width of its
        edges' returns, is not the world's); then memory_proof is asked, whose verdict ends the
        run at the end of this step.

        Two tries: with the body's minimum margin, then with the body alone (a narrow door is
        worth a look from close by, where the scan is sharper; the follower decides there)."""
        route = planned if planned is not None else self.plan(obs)
        if route is None:
            route = self.plan(obs, relaxed=True)
        if route is None:
            self._proof = self._proof or self.memory_proof(obs)
            return False
        if self.mode is Mode.ROUTE:
            # a new plan on the way is no progress on it: the stall clock runs on (a rover parked
            # where every scan closes and reopens the way used to re-plan forever)
            self._route_best = (self._route_cost(route, obs.pose.point), self._route_best[1])
        else:
            self._route_best = (UNREACHED, obs.t_s)
        self.route = route
        self.mode = Mode.ROUTE
        self._door = None
        self._left = None   # the memory decides from here: a meet after this way is no re-meet
        self._exit = None   # and no leave point of a circuit before it holds after it
        self.revisits.start(obs.pose.point)
        return True

    def memory_proof(self, obs: Observation) -> str | None:
        """The unreachable verdict the memory alone gives, if any: with narrow beams only (a wide
        sector's return is somewhere on its arc, and its arcs close doors that are open), the
        walls seen more than once leave not even a point a way to the goal
        (:meth:`ObstacleMemory.walled_off`). Conservative by design: a door narrower than the body
        is no proof (the run ends by the circuit or stall rules, or times out), but a door the
        memory has narrowed to a cell never becomes one."""
        if self.memory is None or not self.params.memory_loop or self.view.any_wide or \
                not self.memory.walled_off(obs.t_s, self.goal, obs.pose.point):
            return None
        here = obs.pose.point
        return f"the walls seen from ({here.x_m:.1f}, {here.y_m:.1f}) close every way to the goal"

    def _step(self, obs: Observation) -> VelocityCommand:
        cmd = super()._step(obs)
        if self.mode in (Mode.FOLLOW_LEFT, Mode.FOLLOW_RIGHT) and \
                self.travel_m - self._proof_checked_m >= PROOF_EVERY_M:
            # a wall seen end to end while following it: no event asks the memory, so ask it
            self._proof_checked_m = self.travel_m
            self._proof = self._proof or self.memory_proof(obs)
        if self._proof is not None and self.mode is not Mode.DONE:
            return self.finish(PlanStatus.UNREACHABLE, self._proof)
        return cmd

    def leave_route(self, obs: Observation) -> VelocityCommand:
        """The known way is gone: follow the boundary in front from here (IBA's rules again)."""
        here = obs.pose.point
        self.route = None
        self.mode = Mode.MOTION_TO_GOAL
        self.meet_obstacle(obs, here.distance_to(self.goal))
        return VelocityCommand(0.0, 0.0, mode=self.mode.value)

    def route_step(self, obs: Observation, d_goal: float, moved: float) -> VelocityCommand | None:
        assert self.memory is not None and self.route is not None
        here = obs.pose.point
        p = self.params
        if self.goal_visible(d_goal) and self.memory_line_clear(here, self.goal, d_goal):
            self.mode = Mode.MOTION_TO_GOAL
            self.route = None
            self.on_leave(here, "goal visible")
            self._left = None   # off a known way: no side to keep
            return None
        ahead = self.route.path(here, max_cells=int(ROUTE_CHECK_M / CELL_M))
        if self.memory.version != self.route.version and \
                self.memory.fresh_near(ahead, p.radius_m + p.min_margin_m + CELL_M) and \
                not self.take_route(obs, "the known way closed"):
            return self.leave_route(obs)
        assert self.route is not None
        target = self.route.waypoint(here, p.route_lookahead_m)
        if target is None and self.take_route(obs, "no known way on"):
            target = self.route.waypoint(here, p.route_lookahead_m)
        if target is None:
            return self.leave_route(obs)
        stalled = self._route_stalled(obs)
        if stalled is not None:
            return stalled
        if self.mode is not Mode.ROUTE:
            return None
        heading = wide_heading(self.view, p, here.bearing_to(target), here.distance_to(target), d_goal)
        speed, rate = drive(self.view, p, obs.pose.yaw_rad, heading, d_goal, turn_sign=self._turn_sign)
        if self.view.car is None and speed < ROUTE_BLOCKED_MPS and abs(rate) < ROUTE_BLOCKED_RADPS:
            # the shortcut to the way's far point runs inside the margin drive() keeps (the way
            # is planned at the minimum, round a corner): steer by the way's next stretch instead,
            # which first takes the rover back out to where the way runs. Not for a car: its
            # driver keeps state from call to call (a three-point turn), so it is asked once
            near = self.route.waypoint(here, ROUTE_NEAR_M)
            if near is not None and near.distance_to(target) > CELL_M:
                speed, rate = drive(self.view, p, obs.pose.yaw_rad, here.bearing_to(near), d_goal,
                                    turn_sign=self._turn_sign)
        self._turn_sign = math.copysign(1.0, rate) if speed < 0.02 and rate != 0.0 else 0.0
        return VelocityCommand(speed, rate, mode=Mode.ROUTE.value)

    def _route_stalled(self, obs: Observation) -> VelocityCommand | None:
        """No progress down the known way (its cost-to-goal at the rover) for STALL_S: the way is
        not passable where the memory thought it was (a gap narrower than the body, a corner the
        sensors see sharper from close by). That stretch is marked as an obstacle in the memory,
        for good, and the next way is planned; when none is left, the goal is unreachable."""
        assert self.route is not None and self.memory is not None
        here = obs.pose.point
        cost = self._route_cost(self.route, here)
        best, since = self._route_best
        if cost < best - ROUTE_PROGRESS_M:
            self._route_best = (cost, obs.t_s)
            return None
        if obs.t_s - since <= ROUTE_STALL_S:
            return None
        self.route_stalls += 1
        ahead = self.route.path(here, max_cells=int(ROUTE_BLOCK_M / CELL_M))
        self.memory.block([q for q in ahead if q.distance_to(here) > CELL_M], obs.t_s, spread=1)
        stuck_here = self._route_stall_at is not None and here.distance_to(self._route_stall_at[0]) < 1.0
        self._route_stall_at = (here, self._route_stall_at[1] + 1 if stuck_here and self._route_stall_at else 1)
        if self._route_stall_at[1] < ROUTE_STALLS_IN_PLACE and self.take_route(obs, "the known way was not passable"):
            self._route_best = (UNREACHED, obs.t_s)   # a fresh try on the next way
            return None
        self._route_stall_at = None
        return self.leave_route(obs)

    @staticmethod
    def _route_cost(route: Route, here: Point2D) -> float:
        """The way's cost to the goal from the rover's cell (or the nearest open one)."""
        start = route.path(here, max_cells=0)
        return route.cost_at(start[0]) if start else math.inf


class CircuitExit:
    """Bug1's leave point on a circuit (Lumelsky & Stepanov): the circuit's breadcrumb nearest
    the goal, the way round to it that is shorter (``side`` +1 on, -1 back), and the travel
    after which it is given up (one more circuit's length: the follower may not pass it again)."""

    def __init__(self, point: Point2D, side: int, until_m: float) -> None:
        self.point: Point2D = point
        self.side: int = side
        self.until_m: float = until_m
        self._closest_m = math.inf
        self.reached = False

    @classmethod
    def of(cls, loop: LoopWatch, here: Point2D, goal: Point2D, travel_m: float) -> CircuitExit | None:
        """From the circuit that just closed, ``here`` (a little short of its first crumb): the
        crumb nearest the goal, and which way round is shorter to it by the follower's travel,
        on (to the first crumb, then along the circuit) or back the way it came."""
        crumbs = loop.circuit_crumbs()
        if len(crumbs) < 2:
            return None
        k = int(np.argmin(np.hypot(crumbs[:, 0] - goal.x_m, crumbs[:, 1] - goal.y_m)))
        along_m = float(crumbs[k, 3]) - loop.circuit_start_m
        on_m = here.distance_to(Point2D(float(crumbs[0, 0]), float(crumbs[0, 1]))) + along_m
        back_m = loop.circuit_m - along_m
        return cls(Point2D(float(crumbs[k, 0]), float(crumbs[k, 1])), 1 if on_m <= back_m else -1,
                   travel_m + loop.circuit_m)

    def arrived(self, here: Point2D) -> bool:
        """At the point, or past it (it came within EXIT_PASSING_M and is now EXIT_RECEDE_M
        farther than its closest approach: a pose's jitter is not a pass); once true, true from
        then on (a leave waits for its confirming scans)."""
        gap_m = here.distance_to(self.point)
        self._closest_m = min(self._closest_m, gap_m)
        self.reached = self.reached or gap_m <= EXIT_ARRIVE_M or (
            self._closest_m < EXIT_PASSING_M and gap_m > self._closest_m + EXIT_RECEDE_M)
        return self.reached


def side_of_route(route: Route, here: Point2D, from_rad: float) -> int | None:
    """Which way round the known way goes: RIGHT_TURN when it turns clockwise off ``from_rad``,
    the bearing the follower's sweep starts from (the wall it will follow)."""
    target = route.waypoint(here, 3.0)
    if target is None or target.distance_to(here) < 0.3:
        return None
    off = wrap_angle(here.bearing_to(target) - from_rad)
    if abs(off) < math.radians(2.0):
        return None
    return RIGHT_TURN if off > 0 else LEFT_TURN


class Ring:
    """A scan's narrow beams in bearing order (clockwise), each return placed where the nearest
    surface in its cone is best known. A beam reports the nearest range in its cone, and a point
    on its centre line at that range is off the surface wherever the surface is oblique (in
    front of it), and half a beam into the door beside an obstacle's edge. The rules (the
    comments in __init__; docs/planners.md "Where a return goes in the memory"): a beam on the
    near side of a depth edge goes to its cone's edge away from the jump (such beams used to be
    dropped, which left a wall seen at a grazing angle out of the memory and the known way ran
    through it: a fresh room world, round the whole room, 145.4 m, 6.8 times the shortest path);
    a beam seen past a nearer object's edge goes to its edge away from that object, or stays on
    its centre line where the surface behind recedes; a beam on one oblique surface goes to its
    edge on the nearer neighbour's side. A beam with a far neighbour on both sides (a post seen
    by one beam) could be anywhere in its cone: ``placed`` is False there. ``shifted`` marks the
    beams beside an edge, moved or not: their place is an estimate."""

    def __init__(self, obs: Observation) -> None:
        scan, pose = obs.scan, obs.pose
        fov_all = np.asarray(scan.fov_rad)
        narrow = fov_all <= math.radians(10.0)
        bearing = np.asarray(scan.bearing_rad)[narrow]
        order = np.argsort(np.remainder(bearing, math.tau), kind="stable")
        bearing = bearing[order]
        self.r = np.asarray(scan.range_m, dtype=np.float64)[narrow][order]
        self.fov = fov_all[narrow][order]
        # A neighbour is the next beam round only where the two cones meet (a ring's, not two
        # rangefinders 30 degrees apart, nor the last beam of a partial ring and the first)
        gap = np.remainder(bearing - np.roll(bearing, 1), math.tau)
        meets_prev = (gap > 0.0) & (gap <= 0.5 * (self.fov + np.roll(self.fov, 1)) + NEIGHBOUR_SLACK_RAD)
        meets_next = np.roll(meets_prev, -1)
        known = ~np.isnan(self.r)
        before = np.where(meets_prev & np.roll(known, 1), np.roll(self.r, 1), np.nan)   # NaN: no neighbour
        after = np.where(meets_next & np.roll(known, -1), np.roll(self.r, -1), np.nan)
        far = self.r
        with np.errstate(invalid="ignore"):   # NaN and inf - inf compare False: no edge, no slope
            to_prev, to_next = far + EDGE_JUMP_M < before, far + EDGE_JUMP_M < after    # the near side of an edge
            past_prev, past_next = before + EDGE_JUMP_M < far, after + EDGE_JUMP_M < far  # the far side of one
            d_prev, d_next = far - before, far - after         # > 0: that neighbour is nearer
            smooth = (np.abs(d_prev) <= EDGE_JUMP_M) & (np.abs(d_next) <= EDGE_JUMP_M)
            tie_prev, tie_next = np.abs(d_prev) < RANGE_TIE_M, np.abs(d_next) < RANGE_TIE_M
            slope_prev = smooth & ((tie_prev & ~tie_next) | ((d_prev >= RANGE_TIE_M) & (d_next <= -RANGE_TIE_M)))
            slope_next = smooth & ((tie_next & ~tie_prev) | ((d_next >= RANGE_TIE_M) & (d_prev <= -RANGE_TIE_M)))
            # past a nearer object's edge, away from it unless the surface recedes the other way
            hidden_prev = past_next & ~past_prev & ~(d_prev < -PAST_RECEDE_M)
            hidden_next = past_prev & ~past_next & ~(d_next < -PAST_RECEDE_M)
        self.ok = np.isfinite(self.r)
        self.placed = self.ok & ~(to_prev & to_next)
        edge = to_prev | to_next
        past = past_prev | past_next
        self.shifted = self.placed & (edge | past)   # beside an edge: the place is an estimate
        # Toward the previous beam (clockwise order): a near-side edge beam away from its jump; a
        # beam seen past a nearer object's edge away from that object (the visible part of its
        # cone), unless the other neighbour is more than PAST_RECEDE_M farther (the surface
        # behind recedes from the object: its nearest point is on the object's side); any other
        # beam between its neighbours' ranges, both within EDGE_JUMP_M (one oblique surface: the
        # nearest point in the cone is at its edge on the nearer side, the surface's foot lying
        # outside the cone), or level with one neighbour to the last mm (a corner on the shared
        # edge of the two cones). Past a door's near jamb the return is the far jamb's: moved
        # toward the near one as on an oblique wall, the point closed the door (rooms: round a
        # room, 102.6 m for 53.3 m).
        toward_prev = np.where(edge, to_next, np.where(past, hidden_prev, slope_prev))
        toward_next = np.where(edge, to_prev, np.where(past, hidden_next, slope_next))
        side = np.where(toward_prev & ~toward_next, -0.5, np.where(toward_next & ~toward_prev, 0.5, 0.0))
        b = bearing + pose.yaw_rad + side * self.fov
        rr = np.where(self.ok, self.r, 0.0)
        self.x, self.y = pose.x_m + rr * np.cos(b), pose.y_m + rr * np.sin(b)


def _segments(ax: FloatArray, ay: FloatArray, bx: FloatArray, by: FloatArray,
              spacing_m: float) -> tuple[FloatArray, FloatArray]:
    """Points every ``spacing_m`` or less strictly between each a and its b, in one pass."""
    if not len(ax):
        return np.zeros(0), np.zeros(0)
    pieces = np.maximum(1, np.ceil(np.hypot(bx - ax, by - ay) / spacing_m).astype(np.int64))
    inner = pieces - 1
    seg = np.repeat(np.arange(len(ax)), inner)
    t = (np.arange(int(inner.sum())) - np.repeat(np.cumsum(inner) - inner, inner) + 1) / pieces[seg]
    return ax[seg] + (bx - ax)[seg] * t, ay[seg] + (by - ay)[seg] * t


def bridged_hits(ring: Ring, max_gap_m: float) -> tuple[FloatArray, FloatArray]:
    """Points along the segment between consecutive placed returns (in bearing order) that lie closer than
    ``max_gap_m`` (the body's width: no way through there): a wall seen at a grazing angle is
    hit only every few decimetres, and the memory must not think it porous."""
    if np.count_nonzero(ring.placed) < 2:
        return np.zeros(0), np.zeros(0)
    x, y = ring.x[ring.placed], ring.y[ring.placed]
    nx, ny = np.roll(x, -1), np.roll(y, -1)
    gap = np.hypot(nx - x, ny - y)
    join = (gap < max_gap_m) & (gap > CELL_M * 0.5)
    return _segments(x[join], y[join], nx[join], ny[join], CELL_M * 0.5)


def narrow_hits(ring: Ring) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """A scan's placed narrow-beam returns (:class:`Ring`), and which are close enough that
    half the beam's width there is at most PROOF_BESIDE_M and that are not beside an edge
    (``Ring.shifted``): those alone may build a proof's walls."""
    keep = ring.placed
    close = (ring.r[keep] * np.tan(0.5 * ring.fov[keep]) <= PROOF_BESIDE_M) & ~ring.shifted[keep]
    return ring.x[keep], ring.y[keep], close


def sensed_points(view: RangeView, obs: Observation, max_gap_m: float) -> tuple[
        FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, int]:
    """What this step adds to the memory (world frame): the obstacle points of narrow beams where
    :class:`Ring` places them, with the gaps narrower than the body between neighbours bridged; those
    of wide sectors as the view has them (spread over the arc, carved by recent free cones); and
    points inside this scan's free cones. A narrow beam vouches for FREE_SHARE of its range (a ray
    meeting a wall at a shallow angle runs within a cell of it for its last stretch); a wide
    sector for its whole cone short of its return, which is what its reading means. The last
    value is how many of the obstacle points lead as direct returns (the bridges follow)."""
    ring = Ring(obs)
    bx, by = bridged_hits(ring, max_gap_m)
    nx, ny, close = narrow_hits(ring)
    # the returns close enough that a beam's width puts them at most PROOF_BESIDE_M beside the
    # surface it hit lead, so that they alone can count as walls for a proof (walled_off)
    nx, ny = np.concatenate((nx[close], nx[~close])), np.concatenate((ny[close], ny[~close]))
    direct = int(np.count_nonzero(close))
    wide = view.pwide
    scan, pose = obs.scan, obs.pose
    r = np.asarray(scan.range_m, dtype=np.float64)
    ok = ~np.isnan(r)
    empty = np.zeros(0)
    hits = (np.concatenate((nx, bx)), np.concatenate((ny, by)))
    wide_hits = (view.px[wide] + view.x, view.py[wide] + view.y)
    if not ok.any():
        return *hits, *wide_hits, empty, empty, direct
    reach = np.where(np.isfinite(r), r, np.asarray(scan.max_range_m))[ok]
    fov = np.asarray(scan.fov_rad)[ok]
    is_wide = fov > math.radians(10.0)
    reach = np.where(is_wide, reach - np.maximum(FREE_TOLERANCE_M, 0.06 * reach), reach * FREE_SHARE - FREE_TOLERANCE_M)
    bearing = np.asarray(scan.bearing_rad)[ok] + pose.yaw_rad
    k = np.maximum(1, np.ceil(fov / FREE_SPREAD_RAD)).astype(np.int64)
    kmax = int(k.max())
    frac = np.linspace(-0.45, 0.45, kmax) if kmax > 1 else np.zeros(1)
    # the rays: a wide sector's kmax spread over its cone, a narrow beam's one along its centre
    ray = (k[:, None] > 1) | (np.arange(kmax)[None, :] == 0)                                    # beams x k
    ang = (bearing[:, None] + np.where(k[:, None] > 1, frac[None, :], 0.0) * fov[:, None])[ray]
    radial = np.arange(FREE_FROM_M, float(reach.max(initial=0.0)), CELL_M)                      # samples
    if not len(radial):
        return *hits, *wide_hits, empty, empty, direct
    # each ray's samples short of its reach (radial < reach), and one cosine and sine a ray
    count = np.searchsorted(radial, np.broadcast_to(reach[:, None], ray.shape)[ray], side="left")
    first = np.repeat(np.cumsum(count) - count, count)
    rr = radial[np.arange(int(count.sum())) - first]
    ca, sa = np.repeat(np.cos(ang), count), np.repeat(np.sin(ang), count)
    return *hits, *wide_hits, pose.x_m + rr * ca, pose.y_m + rr * sa, direct
