"""Bug1 (Lumelsky & Stepanov, Algorithmica 2(1-4), 1987).

Rules: drive toward the goal. On meeting an obstacle at hit point H, circle its whole boundary
(here: turning left), remembering the boundary point L nearest the goal. Back at H, go to L the
shorter way round, and leave there toward the goal. If the way toward the goal is blocked at L,
the goal is unreachable. Bound: path <= D + 1.5 * sum of perimeters.
"""

from __future__ import annotations

import enum
import math

from rover_iba.planners.bug_core import BugCore
from rover_iba.types import Observation, PlanStatus, Point2D, VelocityCommand

ARRIVE_M = 0.3


class Phase(enum.Enum):
    CIRCLE = "circle"
    TO_LEAVE_POINT = "to_leave_point"


class Bug1(BugCore):
    name = "bug1"

    def on_follow_start(self, here: Point2D) -> None:
        self.phase = Phase.CIRCLE
        self.leave_point = here
        self.leave_dist_m = here.distance_to(self.goal)
        self.leave_at_travel_m = 0.0
        self._prev_gap = math.inf

    def leave_reason(self, obs: Observation, d_goal: float) -> str:
        here = obs.pose.point
        if self.phase is Phase.CIRCLE:
            if d_goal < self.leave_dist_m:
                self.leave_point, self.leave_dist_m = here, d_goal
                self.leave_at_travel_m = self.loop.travel_m
            return ""
        gap = here.distance_to(self.leave_point)
        passing = gap > self._prev_gap and gap < 3 * ARRIVE_M
        self._prev_gap = gap
        if gap > ARRIVE_M and not passing:
            return ""
        if self.goal_free_m(d_goal) >= min(d_goal, self.params.meet_distance_m + 0.3):
            return "at the boundary point nearest the goal"
        self.finish(PlanStatus.UNREACHABLE, "way to the goal blocked at the point nearest it")
        return ""

    def confirm_steps(self) -> int:
        return 1

    def on_circuit(self, obs: Observation, d_goal: float) -> VelocityCommand | None:
        if self.phase is Phase.TO_LEAVE_POINT:
            return self.finish(PlanStatus.UNREACHABLE, "circled twice without reaching the leave point")
        perimeter = self.loop.circuit_m
        self.phase = Phase.TO_LEAVE_POINT
        self._prev_gap = math.inf
        side = self.follower.side
        ahead_m = (self.leave_at_travel_m - self.loop.circuit_start_m) % perimeter
        if ahead_m > perimeter / 2:
            side = -side  # the shorter way round is back the way it came
        self.begin_follow(side, self.follower.wall_bearing, obs.pose.point, new_obstacle=False)
        return None
