"""DistBug in two readings: Kamon & Rivlin's (``distbug``) and the IBA paper's (``distbug-paper``).

``distbug`` follows Kamon & Rivlin, "Sensory-based motion planning with global proofs", IEEE
Trans. Robotics and Automation 13(6), 1997. Rules: drive toward the goal; on meeting an obstacle
follow its boundary in a fixed direction (here: turn left). Leave at X when the goal is visible,
or when d(X,T) - F <= d_min - Step, with F the free range toward the goal, d_min the least
distance to the goal seen so far and Step a fixed progress quantum. A full circuit back to the
hit point means unreachable. F here is what the robot can actually travel toward the goal before
it would meet the obstacle again (free range minus the meet distance), so every leave promises
real progress.

``distbug-paper`` is the DistBug that Zohaib, Pasha, Javaid & Iqbal compare IBA with ("Intelligent
Bug Algorithm (IBA)", IMTIC 2013, section 2.3; shared/paper/iba-paper.txt): while following the
edge the robot compares its distance to the goal from its next position with that from its
current one, and leaves where d_next > d_current, i.e. at the first local minimum of the goal
distance along the edge (its Fig. 3a: "the leaving point having minimum distance to
destination"). The paper states nothing more, so three readings are ours:

* a minimum counts once the distance has come down by LOCAL_MIN_HYSTERESIS_M (1 mm) and then
  gone back up by as much: the start of the edge, where the distance usually rises first, is no
  minimum. 1 mm is above the follower's step-to-step jitter along a straight face and small
  enough to leave within about 0.3 m of a minimum 30 m from the goal (the distance is flat
  there: a rise h comes sqrt(2 d h) past the minimum);
* a minimum from which the way toward the goal is blocked (a concave pocket) is passed by, since
  "move to goal" could not move from it; the next one is taken;
* leaving twice within ``loop_radius_m`` of the same point is a cycle that the rule cannot break,
  and the goal is reported unreachable, so that every run ends (with BugCore's own nets: a full
  circuit, the stall watchdog, the follow-travel bound).
"""

from __future__ import annotations

import math

from rover_iba.planners.base import PlannerParams
from rover_iba.planners.bug_core import BugCore
from rover_iba.types import Observation, PlanStatus, Point2D, Pose2D

LOCAL_MIN_HYSTERESIS_M = 0.001  # see the module docstring
LEAVE_FREE_EXTRA_M = 0.3        # the way to the goal must be free this much past the meet distance


class LocalMinimumWatch:
    """Finds local minima of a sequence of distances, with hysteresis.

    ``update`` returns True on the sample that has risen ``hysteresis_m`` above the lowest value
    seen since the sequence last fell ``hysteresis_m`` below its highest: the minimum was just
    passed. Then it waits for a new fall before it can report another.
    """

    def __init__(self, hysteresis_m: float) -> None:
        self.hysteresis_m = hysteresis_m
        self.start()

    def start(self) -> None:
        self.high_m = float("-inf")
        self.low_m = float("inf")
        self.falling = False

    def update(self, d_m: float) -> bool:
        if not self.falling:
            self.high_m = max(self.high_m, d_m)
            if d_m <= self.high_m - self.hysteresis_m:
                self.falling = True
                self.low_m = d_m
            return False
        self.low_m = min(self.low_m, d_m)
        if d_m >= self.low_m + self.hysteresis_m:
            self.falling = False
            self.high_m = d_m
            return True
        return False


class DistBug(BugCore):
    name = "distbug"

    def __init__(self, params: PlannerParams, paper_rule: bool = False) -> None:
        super().__init__(params)
        self.paper_rule = paper_rule
        if paper_rule:
            self.name = "distbug-paper"
            self.standstill_s = math.inf   # the paper states no such rule
        self.minimum = LocalMinimumWatch(LOCAL_MIN_HYSTERESIS_M)

    def reset(self, start: Pose2D, goal: Point2D) -> None:
        super().reset(start, goal)
        self.leave_points: list[Point2D] = []
        self.minima_passed = 0   # minima passed by because the way to the goal was blocked

    def on_follow_start(self, here: Point2D) -> None:
        self.minimum.start()

    def confirm_steps(self) -> int:
        # The paper's rule is an event (the step on which d starts to grow), not a condition
        # that persists, so it cannot be asked to hold on two scans.
        return 1 if self.paper_rule else self.params.leave_confirm_steps

    def leave_reason(self, obs: Observation, d_goal: float) -> str:
        if self.paper_rule:
            return self._paper_leave(obs.pose.point, d_goal)
        if self.goal_visible(d_goal):
            return "goal visible"
        if self.progress_if_leaving(d_goal) <= self.d_min_m - self.params.progress_step_m:
            return "free range promises progress"
        return ""

    def _paper_leave(self, here: Point2D, d_goal: float) -> str:
        if not self.minimum.update(d_goal):
            return ""
        if self.goal_free_m(d_goal) < min(d_goal, self.params.meet_distance_m + LEAVE_FREE_EXTRA_M):
            self.minima_passed += 1
            return ""
        if any(here.distance_to(p) <= self.params.loop_radius_m for p in self.leave_points):
            self.finish(PlanStatus.UNREACHABLE,
                        f"left the boundary at ({here.x_m:.1f}, {here.y_m:.1f}) twice: a cycle")
            return ""
        return "first local minimum of the goal distance (d_next > d_current)"

    def on_leave(self, here: Point2D, reason: str) -> None:
        self.leave_points.append(here)
