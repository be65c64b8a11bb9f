"""DistBug (Kamon & Rivlin, "Sensory-based motion planning with global proofs", IEEE Trans.
Robotics and Automation 13(6), 1997).

Rules: drive toward the goal; on meeting an obstacle follow its boundary in a fixed direction
(here: turn left). Leave at X when the goal is visible, or when d(X,T) - F <= d_min - Step, with
F the free range toward the goal, d_min the least distance to the goal seen so far and Step a
fixed progress quantum. A full circuit back to the hit point means unreachable.

F here is what the robot can actually travel toward the goal before it would meet the obstacle
again (free range minus the meet distance), so every leave promises real progress.
"""

from __future__ import annotations

from rover_iba.planners.bug_core import BugCore
from rover_iba.types import Observation


class DistBug(BugCore):
    name = "distbug"

    def leave_reason(self, obs: Observation, d_goal: float) -> str:
        if self.goal_visible(d_goal):
            return "goal visible"
        if self.progress_if_leaving(d_goal) <= self.d_min_m - self.params.progress_step_m:
            return "free range promises progress"
        return ""
