"""Shared perception and boundary-following geometry for every Bug-family planner.

Three pieces, used by all five planners so that they differ only in their decision rules:

* :class:`RangeView` turns the latest :class:`RangeScan` into obstacle points in the world frame.
  A reading that goes missing (NaN) keeps its last valid value for ``reading_hold_s``, so one
  dropout never opens a phantom gap; a sector reading (wide field of view) is spread across its
  whole arc, so an 8-sector proximity sensor is treated conservatively.
* Corridor tests for a disc robot: how far the body can travel along a heading before a
  corridor of half-width ``radius + margin`` meets a point. Every "is the way free" question
  below is one of these, which is what makes the robot's size explicit (the IBA paper's first
  admitted limit: it treats the robot as a point).
* :class:`BoundaryFollower`: keeps the obstacle on one side by sweeping headings away from the
  nearest obstacle point until a corridor of preferred width is free ("first free heading from
  the wall"). It copes with convex and concave corners and with several adjacent obstacles at
  once (the paper's third limit), and never steers into a gap narrower than the body.

Frames: world NED (x north, y east), headings clockwise from north; ``side`` +1 keeps the
obstacle on the robot's left (the robot goes round it clockwise... seen with north up), -1 on
its right.
"""

from __future__ import annotations

import math

import numpy as np

from rover_iba.planners.base import PlannerParams
from rover_iba.types import FloatArray, Observation, Point2D, RangeScan, wrap_angle

COARSE_SAMPLE_RAD = math.radians(6.0)
FINE_SAMPLE_M = 0.1
SQUEEZE_LEAD_RAD = math.radians(45.0)


class RangeView:
    """Obstacle points (world frame) from the current scan plus briefly held readings."""

    def __init__(self, params: PlannerParams, hold: bool = True) -> None:
        self.params = params
        self.hold = hold
        self._n = -1
        self.dropped_readings = 0

    def _init(self, scan: RangeScan) -> None:
        n = len(scan)
        self._n = n
        self._angle = np.zeros(n)        # world heading of the beam centre when measured
        self._origin = np.zeros((n, 2))  # where the vehicle was
        self._range = np.full(n, np.nan)
        self._t = np.full(n, -np.inf)
        self._fov = np.asarray(scan.fov_rad, dtype=np.float64).copy()
        self._max_range = np.asarray(scan.max_range_m, dtype=np.float64).copy()
        k = np.maximum(1, np.ceil(self._fov / COARSE_SAMPLE_RAD)).astype(np.int64)
        k = np.where(k > 1, k + 1, 1)
        self._kmax = int(k.max())
        off = np.zeros((n, self._kmax))
        valid = np.zeros((n, self._kmax), dtype=bool)
        for i in range(n):
            if k[i] == 1:
                off[i, 0] = 0.0
            else:
                off[i, : k[i]] = np.linspace(-self._fov[i] / 2, self._fov[i] / 2, k[i])
            valid[i, : k[i]] = True
        self._offsets = off
        self._offset_valid = valid

    def update(self, obs: Observation) -> None:
        scan = obs.scan
        if len(scan) != self._n:
            self._init(scan)
        pose = obs.pose
        r = np.asarray(scan.range_m, dtype=np.float64)
        fresh = ~np.isnan(r)
        self.dropped_readings += int(np.count_nonzero(~fresh))
        world_angle = pose.yaw_rad + np.asarray(scan.bearing_rad, dtype=np.float64)
        self._angle = np.where(fresh, world_angle, self._angle)
        self._origin[fresh] = (pose.x_m, pose.y_m)
        self._range = np.where(fresh, r, self._range)
        self._t = np.where(fresh, obs.t_s, self._t)
        if not self.hold:
            self._range = np.where(fresh, r, np.nan)
        stale = (obs.t_s - self._t) > self.params.reading_hold_s
        self._range = np.where(stale, np.nan, self._range)
        self.x, self.y = pose.x_m, pose.y_m
        self.known = ~np.isnan(self._range)
        hit = self.known & np.isfinite(self._range)
        idx = np.nonzero(hit)[0]
        ang = (self._angle[idx, None] + self._offsets[idx])[self._offset_valid[idx]]
        rr = np.broadcast_to(self._range[idx, None], (len(idx), self._kmax))[self._offset_valid[idx]]
        ox = np.broadcast_to(self._origin[idx, 0:1], (len(idx), self._kmax))[self._offset_valid[idx]]
        oy = np.broadcast_to(self._origin[idx, 1:2], (len(idx), self._kmax))[self._offset_valid[idx]]
        self.px = ox + rr * np.cos(ang) - self.x
        self.py = oy + rr * np.sin(ang) - self.y
        dist = np.hypot(self.px, self.py)
        self.pdist = dist
        self.pbearing = np.arctan2(self.py, self.px)
        near = dist <= self.params.near_range_m
        self.nx, self.ny = self.px[near], self.py[near]
        self.ndist, self.nbearing = dist[near], self.pbearing[near]
        self._hit_idx = idx

    # ------------------------------------------------------------------ queries
    @property
    def nearest_m(self) -> float:
        return float(self.pdist.min()) if len(self.pdist) else math.inf

    def free_distance(self, headings: FloatArray, half_width_m: float) -> FloatArray:
        """Travel along each heading before the body corridor meets a near point."""
        if not len(self.nx):
            return np.full(headings.shape, math.inf)
        c, s = np.cos(headings)[:, None], np.sin(headings)[:, None]
        along = self.nx[None, :] * c + self.ny[None, :] * s
        cross = -self.nx[None, :] * s + self.ny[None, :] * c
        inside = (np.abs(cross) < half_width_m) & (along > 0.0)
        travel = along - np.sqrt(np.maximum(half_width_m * half_width_m - cross * cross, 0.0))
        result: FloatArray = np.where(inside, np.maximum(travel, 0.0), math.inf).min(axis=1)
        return result

    def heading_known(self, heading: float) -> bool:
        """Some beam covers this heading and every beam that does has a valid reading."""
        if self._n <= 0:
            return False
        covering = np.abs(_wrap_array(self._angle - heading)) <= self._fov / 2 + 1e-9
        return bool(np.any(covering) and np.all(self.known[covering]))

    def path_free_m(self, heading: float, half_width_m: float) -> float:
        """Known-free travel along one heading, with every reading (near or far) finely sampled.

        Limited by the sensors' range and by unknown beams: what the robot cannot see is not free.
        """
        covering = np.abs(_wrap_array(self._angle - heading)) <= self._fov / 2 + 1e-9
        if not np.any(covering & self.known):
            return 0.0
        if np.any(covering & ~self.known):
            return 0.0
        limit = float(self._max_range[covering].min())
        idx = self._hit_idx
        if not len(idx):
            return limit
        r = self._range[idx]
        ang = self._angle[idx]
        fov = self._fov[idx]
        # Only arcs that can reach into the corridor matter.
        reach = fov / 2 + np.arcsin(np.minimum(1.0, half_width_m / np.maximum(r, 1e-6))) + 0.05
        sel = np.abs(_wrap_array(ang - heading)) <= reach
        if not np.any(sel):
            return limit
        r, ang, fov = r[sel], ang[sel], fov[sel]
        ox, oy = self._origin[idx][sel, 0] - self.x, self._origin[idx][sel, 1] - self.y
        k = np.maximum(1, np.ceil(r * fov / FINE_SAMPLE_M)).astype(np.int64)
        kmax = int(k.max()) + 1
        frac = np.linspace(-0.5, 0.5, kmax)[None, :] if kmax > 1 else np.zeros((1, 1))
        a = ang[:, None] + frac * fov[:, None]
        qx = (ox[:, None] + r[:, None] * np.cos(a)).ravel()
        qy = (oy[:, None] + r[:, None] * np.sin(a)).ravel()
        c, s = math.cos(heading), math.sin(heading)
        along = qx * c + qy * s
        cross = -qx * s + qy * c
        inside = (np.abs(cross) < half_width_m) & (along > 0.0)
        if not np.any(inside):
            return limit
        travel = along[inside] - np.sqrt(half_width_m * half_width_m - cross[inside] ** 2)
        return float(min(limit, max(0.0, float(travel.min()))))


def _wrap_array(a: FloatArray) -> FloatArray:
    result: FloatArray = np.remainder(a + math.pi, math.tau) - math.pi
    return result


class BoundaryFollower:
    """Follows whatever obstacle lies on ``side`` with the preferred margin, or less if it must."""

    def __init__(self, params: PlannerParams, follow_margin_m: float | None = None) -> None:
        self.params = params
        margin = params.follow_margin_m if follow_margin_m is None else follow_margin_m
        self.w_follow = params.radius_m + margin
        self.w_min = params.radius_m + params.min_margin_m
        n = round(math.tau / params.heading_step_rad)
        self._k: FloatArray = np.arange(n + 1, dtype=np.float64) * (math.tau / n)
        self.side = 1
        self.wall_bearing = 0.0
        self.squeezing = False

    def start(self, side: int, wall_bearing_rad: float) -> None:
        self.side = 1 if side >= 0 else -1
        self.wall_bearing = wall_bearing_rad

    def heading(self, view: RangeView) -> float | None:
        """The heading to drive along, or None when boxed in (turn in place)."""
        if len(view.nbearing):
            rel = np.abs(_wrap_array(view.nbearing - self.wall_bearing))
            cand = rel <= math.radians(100.0)
            if np.any(cand):
                j = int(np.argmin(np.where(cand, view.ndist, math.inf)))
                self.wall_bearing = float(view.nbearing[j])
        headings: FloatArray = self.wall_bearing + self.side * self._k
        look = self.params.follow_lookahead_m
        roomy = view.free_distance(headings, self.w_follow) >= look
        tight = view.free_distance(headings, self.w_min) >= look
        i_roomy = int(np.argmax(roomy)) if np.any(roomy) else None
        i_tight = int(np.argmax(tight)) if np.any(tight) else None
        if i_tight is None:
            self.squeezing = False
            return None
        # A gap the body fits through but the preferred margin does not (a doorway): take it when
        # it opens well before the roomy heading, i.e. it really is a way on the wall's side.
        self.squeezing = i_roomy is None or (i_roomy - i_tight) * self.params.heading_step_rad > SQUEEZE_LEAD_RAD
        pick = i_tight if self.squeezing else i_roomy
        assert pick is not None
        return float(wrap_angle(float(headings[pick])))


def drive(view: RangeView, params: PlannerParams, yaw_rad: float, heading_rad: float | None,
          dist_to_goal_m: float | None = None, turn_sign: float = 0.0) -> tuple[float, float]:
    """(speed, yaw rate) that turns toward the heading and never outruns the free space ahead.

    ``turn_sign`` (the sign of the last turn) keeps a near-reversal turning the same way, so
    that a target wobbling around 180 degrees behind cannot flip the turn every tick.
    """
    if heading_rad is None:
        return 0.0, params.max_yaw_rate_radps * 0.5
    err = wrap_angle(heading_rad - yaw_rad)
    if abs(err) > math.radians(150.0) and turn_sign != 0.0 and (err > 0) != (turn_sign > 0):
        err = err + math.tau if err < 0 else err - math.tau
    yaw_rate = max(-params.max_yaw_rate_radps, min(params.max_yaw_rate_radps,
                                                   params.yaw_gain_per_s * err))
    if abs(err) > math.radians(70.0):
        return 0.0, yaw_rate
    if not view.heading_known(yaw_rad):
        return 0.0, yaw_rate  # what the sensors cannot see is not free
    speed = params.max_speed_mps * math.cos(err) ** 2
    ahead = float(view.free_distance(np.array([yaw_rad]), params.radius_m + params.min_margin_m)[0])
    speed = min(speed, math.sqrt(2.0 * params.max_decel_mps2 * max(0.0, ahead - 0.05)))
    if dist_to_goal_m is not None:
        speed = min(speed, math.sqrt(2.0 * 0.5 * params.max_decel_mps2 * max(0.0, dist_to_goal_m)) + 0.05)
    return max(0.0, speed), yaw_rate


class LoopWatch:
    """Notices the robot coming back round to where it started following (a full circuit).

    The reference point is taken once the follower has settled on the boundary (after
    ``REFERENCE_AFTER_M`` of following), not at the meet point, which lies farther out than the
    path the follower then keeps.
    """

    REFERENCE_AFTER_M = 2.0

    def __init__(self, params: PlannerParams) -> None:
        self.radius = params.loop_radius_m
        self.start(Point2D(0.0, 0.0))

    def start(self, at: Point2D) -> None:
        self.ref: Point2D | None = None
        self.ref_heading = 0.0
        self.travel_m = 0.0
        self.left = False

    @property
    def since_ref_m(self) -> float:
        """Travel since the reference point (negative before it is taken)."""
        return self.travel_m - self.REFERENCE_AFTER_M

    def update(self, at: Point2D, yaw_rad: float, moved_m: float) -> bool:
        """True once the robot is back at the reference point, heading the same way."""
        self.travel_m += moved_m
        if self.ref is None:
            if self.travel_m >= self.REFERENCE_AFTER_M:
                self.ref, self.ref_heading = at, yaw_rad
            return False
        d = at.distance_to(self.ref)
        if d > 2.5 * self.radius:
            self.left = True
        return (self.left and d < self.radius and self.since_ref_m > 6.0 * self.radius
                and abs(wrap_angle(yaw_rad - self.ref_heading)) < math.radians(100.0))
