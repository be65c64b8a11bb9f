"""TangentBug (Kamon, Rivlin & Rimon, "A new range-sensor based globally convergent navigation
algorithm for mobile robots", IEEE ICRA 1996; also Choset et al., "Principles of Robot Motion",
MIT Press 2005, section 2.3).

Rules: in motion to goal, head straight for the goal when the way is free; otherwise head for the
endpoint O of a visible obstacle edge (a discontinuity of the range picture) that minimises the
heuristic d(x, O) + d(O, T). When that heuristic stops decreasing (a local minimum), follow the
boundary in the direction of the chosen endpoint, recording d_followed, the least distance to T
seen on it. Leave when d_reach < d_followed, d_reach being the least distance to T of the visible
free space (here: the point reachable straight toward T). A full circuit means unreachable.
"""

from __future__ import annotations

import math

import numpy as np

from rover_iba.planners.boundary import drive
from rover_iba.planners.bug_core import LEFT_TURN, RIGHT_TURN, BugCore, Mode
from rover_iba.types import Observation, Point2D, Pose2D, VelocityCommand, wrap_angle

EDGE_JUMP_M = 1.0          # a range jump this large between neighbouring beams is an edge
LOCAL_MIN_SLACK_M = 0.3    # heuristic rise that counts as a local minimum
MIN_STEER_FREE_M = 0.6


class TangentBug(BugCore):
    name = "tangentbug"

    def reset(self, start: Pose2D, goal: Point2D) -> None:
        super().reset(start, goal)
        self._h_best = math.inf
        self._rising = 0
        self._d_followed = math.inf

    def _endpoints(self, here: Point2D) -> list[tuple[float, float, int]]:
        """(heuristic, heading that passes the edge, side) for every visible edge."""
        r, ang, fov = self.view.beams()
        out: list[tuple[float, float, int]] = []
        w = self.follower.w_follow
        order = np.argsort(np.remainder(ang, math.tau))
        for a, b in zip(order, np.roll(order, -1), strict=True):
            ra, rb = r[a], r[b]
            if np.isnan(ra) or np.isnan(rb):
                continue
            for near, far, sign in ((a, b, 1), (b, a, -1)):
                rn, rf = r[near], r[far]
                if not math.isfinite(rn) or (math.isfinite(rf) and rf - rn < EDGE_JUMP_M):
                    continue
                edge_angle = ang[near] + sign * fov[near] / 2
                ox = here.x_m + rn * math.cos(edge_angle)
                oy = here.y_m + rn * math.sin(edge_angle)
                o = Point2D(ox, oy)
                pass_heading = edge_angle + sign * math.asin(min(1.0, w / max(rn, w)))
                h = here.distance_to(o) + o.distance_to(self.goal)
                out.append((h, float(pass_heading), RIGHT_TURN if sign > 0 else LEFT_TURN))
        return out

    def motion_to_goal(self, obs: Observation, d_goal: float) -> VelocityCommand | None:
        here = obs.pose.point
        free = self.goal_free_m(d_goal)
        if free >= min(d_goal, self.params.meet_distance_m):
            h = d_goal
            heading = here.bearing_to(self.goal)
            side = LEFT_TURN
        else:
            cands = [c for c in self._endpoints(here)
                     if float(self.view.free_distance(np.array([c[1]]), self.w_goal)[0][0])
                     >= MIN_STEER_FREE_M]
            if not cands:
                self.meet_obstacle(obs, d_goal)
                return None
            h, heading, side = min(cands)
        if h > self._h_best + LOCAL_MIN_SLACK_M:
            self._rising += 1
            if self._rising >= 3:
                self.hits += 1
                self.hit_point, self.hit_dist_m = here, d_goal
                self.begin_follow(side, wrap_angle(heading - side * math.pi / 2), here)
                return None
        else:
            self._rising = 0
        self._h_best = min(self._h_best, h)
        speed, rate = drive(self.view, self.params, obs.pose.yaw_rad, heading, d_goal)
        return VelocityCommand(speed, rate, mode=Mode.MOTION_TO_GOAL.value)

    def choose_side(self, obs: Observation, d_goal: float) -> int:
        cands = self._endpoints(obs.pose.point)
        return min(cands)[2] if cands else LEFT_TURN

    def on_follow_start(self, here: Point2D) -> None:
        self._d_followed = here.distance_to(self.goal)

    def on_leave(self, here: Point2D, reason: str) -> None:
        self._h_best = math.inf
        self._rising = 0

    def leave_reason(self, obs: Observation, d_goal: float) -> str:
        self._d_followed = min(self._d_followed, d_goal)
        if self.goal_visible(d_goal):
            return "goal visible"
        if self.progress_if_leaving(d_goal) < self._d_followed - self.params.progress_step_m:
            return "d_reach < d_followed"
        return ""
