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
  obstacle reports the goal unreachable, so every run ends.

Bidirectional mechanism, as implemented here: at the meet point the robot looks both ways along
the obstacle from the goal direction, finds the first free heading on each side and the obstacle
edge there, and turns toward the side whose edge promises the shorter way d(X,E) + d(E,T), the
same heuristic TangentBug uses for its endpoints.
"""

from __future__ import annotations

import math

import numpy as np

from rover_iba.planners.base import PlannerParams
from rover_iba.planners.bug_core import LEFT_TURN, RIGHT_TURN, BugCore
from rover_iba.types import FloatArray, Observation, Point2D, VelocityCommand

SIDE_SWEEP_STEP_RAD = math.radians(5.0)
EDGE_CLEAR_M = 2.0       # a heading counts as passing the obstacle's edge when this much is free
FREE_PATH_EXTRA_M = 1.0  # "free toward the goal": this much beyond the meet distance is seen clear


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

    def __init__(self, params: PlannerParams, paper_rules: bool = False) -> None:
        self.paper_rules = paper_rules
        super().__init__(params, params.min_margin_m + 0.1 if paper_rules else None,
                         hold_readings=not paper_rules)
        if paper_rules:
            self.name = "iba-paper"

    def choose_side(self, obs: Observation, d_goal: float) -> int:
        return choose_side_by_edges(self, obs, LEFT_TURN)

    def confirm_steps(self) -> int:
        return 1 if self.paper_rules else self.params.leave_confirm_steps

    def leave_reason(self, obs: Observation, d_goal: float) -> str:
        if self.goal_visible(d_goal):
            return "goal visible"
        free = self.goal_free_m(d_goal)
        if free < min(d_goal, self.params.meet_distance_m + FREE_PATH_EXTRA_M):
            return ""
        if self.paper_rules:
            return "free path toward the goal"
        # The progress guard: closer than where this obstacle was met, or DistBug's promise.
        step = self.params.progress_step_m
        if (d_goal < self.hit_dist_m - step
                or self.progress_if_leaving(d_goal) <= self.d_min_m - step):
            return "free path toward the goal"
        return ""

    def on_circuit(self, obs: Observation, d_goal: float) -> VelocityCommand | None:
        if self.paper_rules:
            return None  # the paper has no such rule: keep following (the run may time out)
        return super().on_circuit(obs, d_goal)
