"""The skeleton every Bug-family planner shares: motion to goal, meeting an obstacle, following
its boundary, leaving it, and the safety nets that make every run end.

A concrete planner overrides the decision hooks (:meth:`BugCore.choose_side`,
:meth:`BugCore.leave_reason`, :meth:`BugCore.on_circuit`) and nothing else of the geometry,
which lives in :mod:`rover_iba.planners.boundary`.
"""

from __future__ import annotations

import enum
import math

from rover_iba.errors import PlanningError
from rover_iba.planners.base import PlannerParams
from rover_iba.planners.boundary import BoundaryFollower, LoopWatch, RangeView, drive, wide_heading
from rover_iba.types import Observation, PlanStatus, Point2D, Pose2D, VelocityCommand, wrap_angle

LEFT_TURN = -1   # obstacle kept on the robot's right: the classic "turn left" convention
RIGHT_TURN = 1   # obstacle kept on the robot's left

FOLLOW_TRAVEL_LIMIT_M = 2000.0      # last resort against a follower that never closes its circuit
STALL_S = 15.0                      # a stall: this long ...
STALL_RADIUS_M = 0.5                # ... without leaving a circle this wide
STALL_NO_SQUEEZE_M = 5.0            # first answer: keep the preferred margin for this far
STALL_GIVE_UP = 5                   # stalls on one obstacle before reporting unreachable (iba: see on_stuck there)
# Whatever the mode: standing this long inside a STALL_RADIUS_M circle ends the run as unreachable.
# The stall rules above count per obstacle and per known way, and a rover that cycles between
# them (a car boxed in between a blocked arc ahead and a reverse the setpoint safety will not
# allow) resets both counts each time round; this bound does not reset. A little over two of the
# longest escalations (a known way's three stalls, 36 s, then following's five, 75 s): a rover that stood
# 129 s and then found its way out (a fresh 8-sector world) is let go on. (iba tries a place stuck at
# once more, round the other way: standing there all along, 36 + 150 s, still inside the bound.)
STANDSTILL_GIVE_UP_S = 240.0
# A car that cannot reverse (PX4's OFFBOARD, or a config that says so) has nothing left to try once
# it has stood through both sides' escalations (a stall every STALL_S): standing on does not open an
# arc, and an autopilot that does not hold a stopped rover quite still (PX4's SIH rover crept 4-10 mm/s
# under zero-velocity setpoints, measured: docs/px4.md) drifts toward what it faces meanwhile.
NO_REVERSE_STANDSTILL_S = 60.0
TURN_DONE_RAD = math.radians(20.0)  # a turn on the spot counts as done this close to its target


def _anchored(anchor: tuple[Point2D, float] | None, here: Point2D, t_s: float) -> tuple[Point2D, float]:
    """Where and since when the rover has stayed inside a STALL_RADIUS_M circle: ``anchor`` kept
    while ``here`` is inside its circle, a new one from ``here`` and ``t_s`` otherwise."""
    if anchor is None or here.distance_to(anchor[0]) > STALL_RADIUS_M:
        return here, t_s
    return anchor


class Mode(enum.Enum):
    MOTION_TO_GOAL = "motion_to_goal"
    FOLLOW_LEFT = "follow_left"      # obstacle on the robot's right, turning left round it
    FOLLOW_RIGHT = "follow_right"    # obstacle on the robot's left
    ROUTE = "route"                  # along a way found in the memory of what was sensed (iba)
    DONE = "done"


class BugCore:
    """Shared state machine; subclasses decide where to turn and when to leave."""

    name = "bug"
    # Drive at the goal along wide_heading (boundary.py): past a corner at the follow margin.
    # Only iba: Bug2's leave rule needs the rover on the start-goal line, and the others are the
    # baselines as their papers state them.
    widen_passes = False

    def __init__(self, params: PlannerParams, follow_margin_m: float | None = None,
                 hold_readings: bool = True) -> None:
        self.params = params
        self.view = RangeView(params, hold=hold_readings)
        self.follower = BoundaryFollower(params, follow_margin_m)
        self.loop = LoopWatch(params)
        self.w_goal = params.radius_m + params.goal_margin_m
        boxed_for_good = params.car and params.max_reverse_speed_mps <= 0.0
        self.standstill_s = NO_REVERSE_STANDSTILL_S if boxed_for_good else STANDSTILL_GIVE_UP_S   # paper's: inf
        self._ready = False

    # ------------------------------------------------------------------ lifecycle
    def reset(self, start: Pose2D, goal: Point2D) -> None:
        self.start_point = start.point
        self.goal = goal
        self.mode = Mode.MOTION_TO_GOAL
        self.d_min_m = start.point.distance_to(goal)   # least distance to the goal so far
        self.travel_m = 0.0
        self.hits = 0
        self.hit_point = start.point
        self.hit_dist_m = self.d_min_m
        self.follow_travel_m = 0.0
        self._last: Point2D | None = None
        self._confirm = 0
        self._turn_target: float | None = None
        self._goal_free: float | None = None
        self._turn_sign = 0.0
        self._stall_anchor: tuple[Point2D, float] | None = None
        self._still: tuple[Point2D, float] | None = None   # where the rover stood still since when
        self._yaw = start.yaw_rad
        self._no_squeeze_until_m = 0.0
        self.stalls = 0
        straight = start.point.distance_to(goal)
        f = self.params.max_travel_factor
        self.max_travel_m = f * max(straight, 1.0) if f > 0 else math.inf
        self._ready = True

    def step(self, obs: Observation) -> VelocityCommand:
        cmd = self._step(obs)
        car = self.view.car
        return cmd if car is None else car.feasible(cmd)   # a car: nothing it cannot do goes out

    def _step(self, obs: Observation) -> VelocityCommand:
        if not self._ready:
            raise PlanningError(f"{self.name}: step() before reset()")
        self._yaw = obs.pose.yaw_rad
        if self.mode is Mode.DONE:
            return VelocityCommand.stop(self._final, self.mode.value, self._final_note)
        here = obs.pose.point
        moved = 0.0 if self._last is None else here.distance_to(self._last)
        self._last = here
        self.travel_m += moved
        self.view.update(obs)
        self.on_sensed(obs)
        self._goal_free = None
        d_goal = here.distance_to(self.goal)
        self.d_min_m = min(self.d_min_m, d_goal)
        if d_goal <= self.params.goal_tolerance_m:
            return self.finish(PlanStatus.REACHED, f"goal reached after {self.travel_m:.1f} m")
        if self.travel_m > self.max_travel_m:
            return self.finish(PlanStatus.UNREACHABLE, "travel bound exceeded")
        self._still = _anchored(self._still, here, obs.t_s)
        if obs.t_s - self._still[1] > self.standstill_s:
            return self.finish(PlanStatus.UNREACHABLE,
                               f"no way out it can drive: within {STALL_RADIUS_M:g} m of ({self._still[0].x_m:.1f}, "
                               f"{self._still[0].y_m:.1f}) for {obs.t_s - self._still[1]:.0f} s, whatever it tried")
        if self.mode is Mode.ROUTE:
            routed = self.route_step(obs, d_goal, moved)
            if routed is not None:
                return routed
        if self.mode is Mode.MOTION_TO_GOAL:
            cmd = self.motion_to_goal(obs, d_goal)
            if cmd is not None:
                return cmd
        self.follow_travel_m += moved
        return self._follow(obs, d_goal, moved)

    def finish(self, status: PlanStatus, note: str) -> VelocityCommand:
        self.mode = Mode.DONE
        self._final, self._final_note = status, note
        return VelocityCommand.stop(status, Mode.DONE.value, note)

    # ------------------------------------------------------------------ behaviours
    def goal_free_m(self, d_goal: float) -> float:
        """Known-free travel straight toward the goal for the body (capped at the goal).

        Asked by several rules in one step, so it is computed once per step.
        """
        if self._goal_free is None:
            bearing = self._last.bearing_to(self.goal) if self._last else 0.0
            free = self.view.path_free_m(bearing, self.w_goal)
            car = self.view.car
            if car is not None and free > 0.0 and not car.can_turn_to(self.view, self._yaw, bearing):
                free = 0.0   # a car must be able to take the heading: its turning arc is blocked
            self._goal_free = free
        return min(d_goal, self._goal_free)

    def motion_to_goal(self, obs: Observation, d_goal: float) -> VelocityCommand | None:
        """Drive at the goal; on meeting an obstacle switch to following and return None."""
        free = self.goal_free_m(d_goal)
        if free >= min(d_goal, self.params.meet_distance_m):
            heading = obs.pose.point.bearing_to(self.goal)
            if self.widen_passes:
                heading = wide_heading(self.view, self.params, heading, d_goal, d_goal)
            speed, rate = drive(self.view, self.params, obs.pose.yaw_rad, heading, d_goal)
            return VelocityCommand(speed, rate, mode=Mode.MOTION_TO_GOAL.value)
        self.meet_obstacle(obs, d_goal)
        return None

    def meet_obstacle(self, obs: Observation, d_goal: float) -> None:
        here = obs.pose.point
        self.hits += 1
        self.hit_point, self.hit_dist_m = here, d_goal
        side = self.choose_side(obs, d_goal)
        if self.view.car is not None:
            side = self.car_side(obs, side, here.bearing_to(self.goal))
        self.begin_follow(side, here.bearing_to(self.goal), here)

    def car_side(self, obs: Observation, side: int, wall_bearing_rad: float) -> int:
        """A car keeps the chosen side unless only the other side's first heading is one it can
        take driving forward (its turning arc free); a disc can always turn either way."""
        car = self.view.car
        assert car is not None
        ok = []
        for s in (side, -side):
            self.follower.start(s, wall_bearing_rad)
            h = self.follower.heading(self.view)
            ok.append(h is not None and car.can_turn_to(self.view, obs.pose.yaw_rad, h))
        return -side if ok == [False, True] else side

    def begin_follow(self, side: int, wall_bearing_rad: float, here: Point2D,
                     new_obstacle: bool = True) -> None:
        """Start following; ``new_obstacle=False`` only turns round on the same obstacle."""
        self.follower.start(side, wall_bearing_rad)
        self.loop.start(here)
        self.follow_travel_m = 0.0
        self._confirm = 0
        self._turn_target = None
        self.mode = Mode.FOLLOW_RIGHT if side == RIGHT_TURN else Mode.FOLLOW_LEFT
        if new_obstacle:
            self.stalls = 0
            self.on_follow_start(here)

    def _watch_stall(self, obs: Observation) -> VelocityCommand | None:
        """Escalating answers to a follower that gets nowhere (STALL_S inside a STALL_RADIUS_M
        circle): typically dithering at a gap it can barely see or fit.

        1. keep to the preferred margin for the next STALL_NO_SQUEEZE_M of travel;
        2. then go round the other way (the Bug family's classic escape);
        3. after STALL_GIVE_UP stalls on one obstacle, report the goal unreachable: the run must end.
        """
        here = obs.pose.point
        self._stall_anchor = _anchored(self._stall_anchor, here, obs.t_s)
        if obs.t_s - self._stall_anchor[1] > STALL_S:
            self.stalls += 1
            self._stall_anchor = (here, obs.t_s)
            answer = self.on_stall(obs)
            if answer is not None:
                return answer
        self.follower.allow_squeeze = self.travel_m >= self._no_squeeze_until_m
        return None

    def on_stall(self, obs: Observation) -> VelocityCommand | None:
        """The escalation of :meth:`_watch_stall` (``self.stalls`` counts them)."""
        if self.stalls >= STALL_GIVE_UP:
            return self.on_stuck(obs)
        if self.stalls % 2 == 1:
            self._no_squeeze_until_m = self.travel_m + STALL_NO_SQUEEZE_M
        else:
            self.begin_follow(-self.follower.side, self.follower.wall_bearing, obs.pose.point,
                              new_obstacle=False)
        return None

    def _follow(self, obs: Observation, d_goal: float, moved: float) -> VelocityCommand:
        here = obs.pose.point
        stalled = self._watch_stall(obs)
        if stalled is not None:
            return stalled
        if self.loop.update(here, obs.pose.yaw_rad, moved):
            verdict = self.on_circuit(obs, d_goal)
            if verdict is not None:
                return verdict
        if self.follow_travel_m > FOLLOW_TRAVEL_LIMIT_M:
            return self.finish(PlanStatus.UNREACHABLE, "boundary followed too long without leaving")
        reason = self.leave_reason(obs, d_goal)
        if self.mode is Mode.DONE:  # a leave test may conclude the goal is unreachable
            return VelocityCommand.stop(self._final, self.mode.value, self._final_note)
        if reason:
            self._confirm += 1
            if self._confirm >= self.confirm_steps():
                self.mode = Mode.MOTION_TO_GOAL
                self._confirm = 0
                self.on_leave(here, reason)
                cmd = self.motion_to_goal(obs, d_goal)
                if cmd is not None:
                    return cmd
        else:
            self._confirm = 0
        heading = self.follower.heading(self.view, track_wall=self._turn_target is None)
        # Turning on the spot, the beams sweep across the obstacle and the follower's answer can
        # hop between far-apart headings; finish the turn that was started (turning on the spot
        # is always safe for a disc), then look again, so the rover cannot dither in place.
        if (self._turn_target is not None
                and abs(wrap_angle(self._turn_target - obs.pose.yaw_rad)) > TURN_DONE_RAD):
            heading = self._turn_target
        speed, rate = drive(self.view, self.params, obs.pose.yaw_rad, heading,
                            turn_sign=self._turn_sign)
        self._turn_target = heading if speed < 0.02 else None
        self._turn_sign = math.copysign(1.0, rate) if speed < 0.02 and rate != 0.0 else 0.0
        return VelocityCommand(speed, rate, mode=self.mode.value, squeezing=self.follower.squeezing)

    # ------------------------------------------------------------------ hooks
    def confirm_steps(self) -> int:
        return self.params.leave_confirm_steps

    def choose_side(self, obs: Observation, d_goal: float) -> int:
        return LEFT_TURN

    def leave_reason(self, obs: Observation, d_goal: float) -> str:
        """Non-empty when the robot should leave the boundary now."""
        return ""

    def on_follow_start(self, here: Point2D) -> None:
        """Called when following begins (after a hit or a direction change)."""

    def on_leave(self, here: Point2D, reason: str) -> None:
        """Called when the robot leaves the boundary."""

    def on_sensed(self, obs: Observation) -> None:
        """Called every step once the range view holds the new scan."""

    def route_step(self, obs: Observation, d_goal: float, moved: float) -> VelocityCommand | None:
        """In ROUTE mode: the command, or None once the mode has changed (then motion to goal)."""
        self.mode = Mode.MOTION_TO_GOAL
        return None

    def on_stuck(self, obs: Observation) -> VelocityCommand:
        """STALL_GIVE_UP stalls on one obstacle: by default the run ends."""
        here = obs.pose.point
        return self.finish(PlanStatus.UNREACHABLE,
                           f"stuck near ({here.x_m:.1f}, {here.y_m:.1f}) after {self.stalls} stalls")

    def on_circuit(self, obs: Observation, d_goal: float) -> VelocityCommand | None:
        """A full circuit of the obstacle without leaving: the classic unreachable test."""
        return self.finish(PlanStatus.UNREACHABLE,
                           f"circled the obstacle met at ({self.hit_point.x_m:.1f}, "
                           f"{self.hit_point.y_m:.1f}) without a way to the goal")

    # ------------------------------------------------------------------ shared leave tests
    def goal_visible(self, d_goal: float) -> bool:
        """The whole straight way to the goal is seen free."""
        return self.goal_free_m(d_goal) >= d_goal - 1e-6

    def progress_if_leaving(self, d_goal: float) -> float:
        """DistBug's test quantity: d(X,T) - F, with F the travel possible before the next meet."""
        free = self.goal_free_m(d_goal)
        return d_goal - max(0.0, free - self.params.meet_distance_m)
