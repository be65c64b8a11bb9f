"""Driving a car (Ackermann steering) toward a heading: arcs it can make, and a three-point turn.

The Bug planners choose a heading; a disc turns to it on the spot (:func:`boundary.drive`). A
car cannot: it yaws only while it moves, never tighter than its minimum turning radius R (the
kinematic bicycle, ``rover_iba/kinematics.py``). :class:`CarDriver` turns the heading into a
(speed, turn rate) pair the car can make, checked against what the sensors show with the car's
rectangle, not a corridor:

* forward along the arc that turns toward the heading (curvature capped at 1/R), as fast as the
  free length of that arc allows (stopping distance, and every command safe to run for the
  autopilot's 3 s, ``rover_iba/setpoint_safety.py``);
* where that arc is blocked (nose-on to a wall, a corner too tight), a reverse-and-turn: back up
  on the opposite lock, which turns the car the same way, until the forward arc is free, then
  drive on (a driver's three-point turn). It reverses only where the space behind has been seen
  free (every beam covering the way back known, and the rectangle's arc clear of every point),
  no faster than ``max_reverse_speed_mps``, for at most REVERSE_MAX_M at a time;
* neither: it stops. The planner's stall watchdog then ends the run as unreachable (a dead end
  narrower than the turning circle with no room to reverse), never a collision.

:meth:`CarDriver.can_turn_to` answers the planners' "can the car take this heading" (leave tests,
side choice) with the same arcs.
"""

from __future__ import annotations

import enum
import math
from typing import TYPE_CHECKING

import numpy as np

from rover_iba.setpoint_safety import Body, bounded_speed, box_distances
from rover_iba.types import FloatArray, VelocityCommand, wrap_angle

if TYPE_CHECKING:
    from rover_iba.planners.base import PlannerParams
    from rover_iba.planners.boundary import RangeView

SAMPLE_M = 0.1                     # arc samples for the body checks
STRAIGHT_RAD = math.radians(25.0)  # a heading this close needs no manoeuvre
TURN_SPEED_FRAC = 0.6              # hard turns at this fraction of full speed
REVERSE_MIN_M = 0.25               # a reverse leg shorter than this is not worth starting
REVERSE_MAX_M = 1.5                # one reverse leg at most this long
FORWARD_CLEAR_M = 0.6              # forward arc free this far (beyond stopping): drive forward
MIN_SPEED_MPS = 0.05


class Gear(enum.Enum):
    FORWARD = "forward"
    REVERSE = "reverse"


def arc_poses(curvature: float, direction: float, length_m: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Body-frame poses of the rear axle (x, y, yaw) every SAMPLE_M along an arc."""
    if abs(curvature) > 1e-9:
        length_m = min(length_m, math.tau / abs(curvature))
    s = np.linspace(0.0, length_m, max(2, math.ceil(length_m / SAMPLE_M) + 1))
    if abs(curvature) < 1e-9:
        return direction * s, np.zeros_like(s), np.zeros_like(s)
    k = curvature
    return direction * np.sin(k * s) / k, (1.0 - np.cos(k * s)) / k, direction * k * s


class CarDriver:
    """Per planner: the gear and the reverse leg under way (a three-point turn spans many ticks)."""

    def __init__(self, params: PlannerParams) -> None:
        self.p = params
        self.body: Body = (params.body_front_m, params.body_rear_m, params.radius_m)
        self.kmax = 1.0 / params.min_turn_radius_m
        self.gear = Gear.FORWARD
        self._reversed_m = 0.0
        self._last_curvature: float | None = None
        self._last_xy: tuple[float, float] | None = None
        self.reverse_legs = 0

    # ------------------------------------------------------------------ geometry
    def _points(self, view: RangeView, yaw: float) -> FloatArray:
        c, s = math.cos(yaw), math.sin(yaw)
        return np.column_stack((view.px * c + view.py * s, -view.px * s + view.py * c))

    def arc_free_m(self, pts: FloatArray, curvature: float, direction: float, length_m: float) -> float:
        """How far the rectangle can go along the arc before it comes within the margin of a point."""
        if not len(pts) or length_m <= 0.0:
            return max(0.0, length_m)
        reach = math.hypot(max(self.body[0], self.body[1]), self.body[2]) + self.p.min_margin_m + length_m
        near = pts[np.hypot(pts[:, 0], pts[:, 1]) <= reach]
        if not len(near):
            return length_m
        x, y, yaw = arc_poses(curvature, direction, length_m)
        d = box_distances(near, x, y, yaw, self.body)
        limit = min(self.p.min_margin_m, float(d[0]) - 0.01)
        bad = np.nonzero(d < limit)[0]
        if not len(bad):
            return float(length_m)
        return float(max(0, int(bad[0]) - 1) * SAMPLE_M)

    def _behind_known_m(self, view: RangeView, yaw: float) -> float:
        """Seen-free distance straight back (every beam covering it valid), body's rear excluded."""
        return view.known_free_m(wrap_angle(yaw + math.pi)) - self.body[1]

    def can_turn_to(self, view: RangeView, yaw: float, heading: float) -> bool:
        """The car can take this heading driving forward: the arc at full lock that turns it there
        (and a little beyond, the body's length) is free."""
        err = wrap_angle(heading - yaw)
        if abs(err) <= STRAIGHT_RAD:
            return True
        k = math.copysign(self.kmax, err)
        need = abs(err) / self.kmax + 0.3
        return self.arc_free_m(self._points(view, yaw), k, 1.0, need) >= need - 1e-6

    def feasible(self, cmd: VelocityCommand) -> VelocityCommand:
        """The command within what the car can do: speed within its limits (reverse only if it
        can), no turn rate at rest, none tighter than the minimum turning radius."""
        p = self.p
        v = max(-p.max_reverse_speed_mps, min(p.max_speed_mps, cmd.speed_mps))
        cap = abs(v) * self.kmax
        w = max(-cap, min(cap, cmd.yaw_rate_radps))
        if v == cmd.speed_mps and w == cmd.yaw_rate_radps:
            return cmd
        return VelocityCommand(v, w, cmd.status, cmd.mode, cmd.note)

    # ------------------------------------------------------------------ the command
    def drive(self, view: RangeView, yaw: float, heading: float | None, dist_to_goal_m: float | None,
              turn_sign: float) -> tuple[float, float]:
        p = self.p
        if self.gear is Gear.REVERSE and self._last_xy is not None:
            self._reversed_m += math.hypot(view.x - self._last_xy[0], view.y - self._last_xy[1])
        self._last_xy = (view.x, view.y)
        pts = self._points(view, yaw)
        if heading is None:          # boxed in: back out straight if the way back is known free
            err = 0.0
        else:
            err = wrap_angle(heading - yaw)
            if abs(err) > math.radians(150.0) and turn_sign != 0.0 and (err > 0) != (turn_sign > 0):
                err = err + math.tau if err < 0 else err - math.tau
        sign = 1.0 if err >= 0.0 else -1.0
        stop_m = p.max_speed_mps ** 2 / (2.0 * p.max_decel_mps2)
        if self.gear is Gear.REVERSE:
            k_fwd = sign * self.kmax
            fwd = self.arc_free_m(pts, k_fwd, 1.0, FORWARD_CLEAR_M + stop_m)
            done = (abs(err) <= STRAIGHT_RAD or fwd >= FORWARD_CLEAR_M + stop_m - 1e-6
                    or self._reversed_m >= REVERSE_MAX_M)
            if not done:
                cmd = self._reverse(view, pts, yaw, sign if heading is not None else 0.0)
                if cmd is not None:
                    return cmd
            self.gear = Gear.FORWARD
        cmd = self._forward(view, pts, yaw, err, heading is None, dist_to_goal_m)
        if cmd is not None:
            return cmd
        if p.max_reverse_speed_mps > 0.0:
            self._reversed_m = 0.0
            back = self._reverse(view, pts, yaw, sign if heading is not None else 0.0, start=True)
            if back is not None:
                self.gear = Gear.REVERSE
                self.reverse_legs += 1
                return back
        self._last_curvature = None
        return 0.0, 0.0

    def _forward(self, view: RangeView, pts: FloatArray, yaw: float, err: float, boxed: bool,
                 dist_to_goal_m: float | None) -> tuple[float, float] | None:
        """Along the arc toward the heading; where that is blocked, along a straighter one (a car
        wedged beside a wall's end gets past it before it turns); None: reverse first."""
        p = self.p
        if boxed or not view.heading_known(yaw):
            return None
        frac = max(TURN_SPEED_FRAC, math.cos(min(abs(err), math.pi / 2)))
        v0 = p.max_speed_mps * frac
        k_want = max(-self.kmax, min(self.kmax, p.yaw_gain_per_s * err / max(v0, 0.1)))
        stop_m = v0 * v0 / (2.0 * p.max_decel_mps2)
        hard = abs(err) > STRAIGHT_RAD
        arcs = [(k_want, min(FORWARD_CLEAR_M, abs(err) / self.kmax) if hard else 0.0)]
        if hard:
            arcs += [(0.5 * k_want, FORWARD_CLEAR_M), (0.0, FORWARD_CLEAR_M)]
        for k, need in arcs:
            free = self.arc_free_m(pts, k, 1.0, stop_m + FORWARD_CLEAR_M)
            if abs(k) < 0.5 * self.kmax:   # nearly straight: also what the beams ahead vouch for
                free = min(free, view.known_free_m(yaw) - p.body_front_m + p.radius_m)
            if free < need or free <= 0.05:
                continue
            v = min(v0, math.sqrt(2.0 * p.max_decel_mps2 * max(0.0, free - 0.05)))
            if dist_to_goal_m is not None:
                v = min(v, math.sqrt(2.0 * 0.5 * p.max_decel_mps2 * max(0.0, dist_to_goal_m)) + 0.05)
            cmd = self._bounded(view, pts, yaw, v, k)
            if cmd is not None:
                return cmd
        return None

    def _reverse(self, view: RangeView, pts: FloatArray, yaw: float, sign: float,
                 start: bool = False) -> tuple[float, float] | None:
        """Backing up on the opposite lock (which turns the car toward the heading), else straight
        back; only into space seen free."""
        p = self.p
        v0 = p.max_reverse_speed_mps
        stop_m = v0 * v0 / (2.0 * p.max_decel_mps2)
        leg = max(0.0, REVERSE_MAX_M - self._reversed_m) + stop_m
        behind = self._behind_known_m(view, yaw)
        first = REVERSE_MIN_M if start else stop_m + 0.05
        for k in ((-sign * self.kmax, 0.0) if sign != 0.0 else (0.0,)):
            free = min(self.arc_free_m(pts, k, -1.0, leg), behind)
            if free < first:
                continue
            v = min(v0, math.sqrt(2.0 * p.max_decel_mps2 * max(0.0, free - 0.05)))
            cmd = self._bounded(view, pts, yaw, -v, k)
            if cmd is not None:
                return cmd
        return None

    def _bounded(self, view: RangeView, pts: FloatArray, yaw: float, v: float,
                 k: float) -> tuple[float, float] | None:
        """The command (speed, turn rate of the arc) made safe to run for the lifetime; None when
        no useful speed is."""
        p = self.p
        if abs(v) < MIN_SPEED_MPS:
            return None
        w = k * v
        if p.setpoint_lifetime_s > 0.0:
            prev = self._last_curvature if p.car_steer_blend > 0.0 else None
            v, w, _ = bounded_speed(v, w, pts, p.setpoint_lifetime_s, p.min_margin_m, p.max_decel_mps2,
                                    body=self.body, previous_curvature=prev)
            if abs(v) < MIN_SPEED_MPS:
                return None
        self._last_curvature = w / v
        return v, w
