"""Bug2 (Lumelsky & Stepanov, "Path-planning strategies for a point mobile automaton moving
amidst unknown obstacles of arbitrary shape", Algorithmica 2(1-4), 1987).

Rules: drive along the m-line (start to goal). On meeting an obstacle at hit point H, follow its
boundary in a fixed direction (here: turn left, obstacle on the right) until the m-line is met
again at a point closer to the goal than H from which the way toward the goal is free; then
leave. Coming back to H without such a point means the goal is unreachable.
"""

from __future__ import annotations

import math

from rover_iba.planners.bug_core import BugCore
from rover_iba.types import Observation, Point2D, Pose2D

M_LINE_TOLERANCE_M = 0.15
CLOSER_BY_M = 0.3


class Bug2(BugCore):
    name = "bug2"

    def reset(self, start: Pose2D, goal: Point2D) -> None:
        super().reset(start, goal)
        self._prev_side: float | None = None

    def _m_line_offset(self, here: Point2D) -> float:
        sx, sy = self.start_point.x_m, self.start_point.y_m
        dx, dy = self.goal.x_m - sx, self.goal.y_m - sy
        return ((here.x_m - sx) * dy - (here.y_m - sy) * dx) / max(math.hypot(dx, dy), 1e-9)

    def on_follow_start(self, here: Point2D) -> None:
        self._prev_side = None

    def leave_reason(self, obs: Observation, d_goal: float) -> str:
        here = obs.pose.point
        offset = self._m_line_offset(here)
        crossed = self._prev_side is not None and (offset > 0) != (self._prev_side > 0)
        self._prev_side = offset
        on_line = abs(offset) <= M_LINE_TOLERANCE_M or crossed
        if not on_line or d_goal >= self.hit_dist_m - CLOSER_BY_M:
            return ""
        free = self.goal_free_m(d_goal)
        if free >= min(d_goal, self.params.meet_distance_m + 0.3):
            return "m-line met closer to the goal"
        return ""

    def confirm_steps(self) -> int:
        return 1  # the m-line is crossed in one step; the free-way test already filters noise
