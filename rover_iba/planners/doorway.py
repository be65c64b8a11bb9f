"""A doorway beside a followed wall: IBA's leave through it (``PlannerParams.doorway_leave``, off by default).

IBA leaves an edge when its sensors see a free path toward the goal. Following a wall with a
doorway in it and the goal beyond, the goal's own bearing seldom runs through the doorway, and
with the 45-degree sectors of ArduPilot's proximity library a doorway is seen open only from
close by, square on: the follower passes it, and the rover circles the whole room (fresh room
worlds, 8 sectors: most of the timeouts). Here the leave test also looks along the headings
within DOOR_FAN_RAD of the goal's bearing for a doorway: a corridor for the body, free for
DOOR_THROUGH_M, with obstacle points on both sides of it within DOOR_JAMB_M of the rover (a
doorway's jambs, not open ground beside a single wall, nor the wall's own end), and takes the
middle of the run of headings that pass, on DistBug's promise: the point DOOR_THROUGH_M along
it is closer to the goal than the closest point reached so far, by the progress step.

Known unsound (a helper's review, docs/planners.md): jambs beside or behind the rover count, so
the doorway it is in or has just passed is found again; the promise is made at the leave and
not kept, so leaves are not bounded by it. Hence off by default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rover_iba.planners.base import PlannerParams
from rover_iba.planners.boundary import RangeView
from rover_iba.types import Point2D

DOOR_FAN_RAD = math.radians(75.0)      # headings this far either side of the goal's bearing ...
DOOR_FAN_STEP_RAD = math.radians(5.0)  # ... every this much
DOOR_MAX_TURN_RAD = math.radians(120.0)  # a doorway is beside the way on, not behind it
DOOR_THROUGH_M = 2.5                   # free this far along: through a wall from a follower's distance
DOOR_JAMB_M = 1.5                      # a jamb within this of the rover, beside the corridor
DOOR_ARRIVE_M = 0.3                    # the point beyond counts as reached this close
DOOR_BLOCKED_M = 0.5                   # driving through: less than this seen free toward the far point, or ...
DOOR_PROGRESS_M = 0.1                  # ... less progress than this ...
DOOR_STALL_S = 3.0                     # ... in this long, and the doorway was not one


@dataclass(frozen=True)
class Doorway:
    """A leave through a doorway: the heading and the point DOOR_THROUGH_M along it."""

    heading_rad: float
    beyond: Point2D


def find_doorway(view: RangeView, params: PlannerParams, here: Point2D, goal: Point2D,
                 best_m: float, yaw_rad: float, wall_turn: int) -> tuple[Doorway | None, Doorway | None]:
    """The doorways nearest the goal's bearing on the followed wall's side of the heading
    ``yaw_rad`` (``wall_turn``: the sign of a turn toward the wall) or straight ahead: through
    that wall, not away from it between two things in the rover's own room. First the one
    whose far point is closer to the goal than ``best_m`` less the progress step (the
    promise, see the module), then the first with or without it (None where there is none).
    A doorway is a run of neighbouring headings that pass; it is taken along the run's middle,
    the farthest from both jambs."""
    goal_rad = here.bearing_to(goal)
    k = int(DOOR_FAN_RAD / DOOR_FAN_STEP_RAD)
    offsets = np.arange(-k, k + 1) * DOOR_FAN_STEP_RAD
    headings = goal_rad + offsets
    ux, uy = np.cos(headings), np.sin(headings)
    # the cheap test first: the heading must turn toward the wall, and not back the way it came
    turn = np.remainder(headings - yaw_rad + math.pi, math.tau) - math.pi
    toward = (turn * wall_turn >= 0.0) & (np.abs(turn) <= DOOR_MAX_TURN_RAD)
    if not toward.any() or not len(view.nx):
        return None, None
    half = params.radius_m + params.goal_margin_m
    (free,) = view.free_distance(headings, half)
    ok = toward & (free >= DOOR_THROUGH_M)
    if not ok.any():
        return None, None
    along = view.nx[None, :] * ux[:, None] + view.ny[None, :] * uy[:, None]
    cross = -view.nx[None, :] * uy[:, None] + view.ny[None, :] * ux[:, None]
    near = (along > -half) & (along < DOOR_JAMB_M)
    left = (near & (cross > half) & (cross < DOOR_JAMB_M)).any(axis=1)
    right = (near & (cross < -half) & (cross > -DOOR_JAMB_M)).any(axis=1)
    ok &= left & right
    # runs of neighbouring headings that pass, nearest the goal's bearing first
    edges = np.flatnonzero(np.diff(np.concatenate(([0], ok.astype(np.int8), [0]))))
    runs = sorted(zip(edges[::2], edges[1::2], strict=True),
                  key=lambda run: float(np.abs(offsets[run[0]:run[1]]).min()))
    first: Doorway | None = None
    for lo, hi in runs:
        i = int((lo + hi - 1) // 2)
        h = float(headings[i])
        if view.path_free_m(h, half) < DOOR_THROUGH_M:   # every reading, finely: what is unknown is not free
            continue
        bx, by = here.x_m + DOOR_THROUGH_M * ux[i], here.y_m + DOOR_THROUGH_M * uy[i]
        door = Doorway(h, Point2D(float(bx), float(by)))
        first = first or door
        if math.hypot(bx - goal.x_m, by - goal.y_m) <= best_m - params.progress_step_m:
            return door, first
    return None, first
