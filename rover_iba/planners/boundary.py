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
from collections import deque

import numpy as np
import numpy.typing as npt

from rover_iba.planners.base import PlannerParams
from rover_iba.planners.car_drive import CarDriver
from rover_iba.setpoint_safety import bounded_speed
from rover_iba.types import FloatArray, Observation, Point2D, RangeScan, wrap_angle

COARSE_SAMPLE_RAD = math.radians(6.0)
FINE_SAMPLE_M = 0.1
SQUEEZE_LEAD_RAD = math.radians(45.0)
SQUEEZE_KEEP_RAD = math.radians(30.0)
VEER_RAD = math.radians(15.0)          # closer to a lone wall than preferred: the turn away from it
WIDE_SECTOR_RAD = math.radians(10.0)   # readings wider than this are carved
CARVE_EDGE_RAD = math.radians(1.0)     # a free cone does not vouch for its own edges
KNOWN_FROM_NEARBY_M = 0.5              # a remembered cone vouches for headings from this close
WALL_POINT_MIN_M = 0.05                # the wall's last place gives no bearing from closer than this
WALL_TRACK_RAD = math.radians(100.0)   # the wall followed: the nearest point this close to its last bearing
PASS_TURN_RAD = math.radians(30.0)     # wide_heading turns the way this far at most ...
PASS_SLACK_M = 0.02                    # ... to the nearest heading this close to the widest berth
PASS_FROM_GOAL_M = 1.5                 # ... and not this close to the goal


class RangeView:
    """Obstacle points (world frame) from the current scan plus briefly held readings.

    Wide sectors are carved: a sector reading says "something at range r somewhere in this arc,
    and nothing nearer anywhere in it". The first half spreads the obstacle over the whole arc;
    the second half is used too: an arc point that lies well inside the free cone of another
    recent reading (taken from another pose or heading in the last ``carve_history`` scans) cannot
    be an obstacle and is dropped. Without it an 8-sector sensor never sees a 1 m doorway open.
    The world is assumed static over that second.
    """

    def __init__(self, params: PlannerParams, hold: bool = True) -> None:
        self.params = params
        self.hold = hold
        self._n = -1
        self.dropped_readings = 0
        self._carvers: tuple[FloatArray, ...] | None = None
        self._history: deque[tuple[FloatArray, ...]] = deque(
            maxlen=max(1, params.carve_history))
        # a car's driver (its gear and reverse leg) lives with the view every planner already has
        self.car = CarDriver(params) if params.car else None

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
        self._wide = self._fov > WIDE_SECTOR_RAD
        self._history.clear()

    def _remember(self, pose_x: float, pose_y: float, world_angle: FloatArray, r: FloatArray) -> None:
        """Keep this scan's free cones (inf = free to max range) for carving."""
        ok = ~np.isnan(r)
        if not np.any(self._wide) or not np.any(ok):
            return
        free_to = np.where(np.isfinite(r), r, self._max_range)[ok]
        n = int(np.count_nonzero(ok))
        axis = world_angle[ok]
        # Cones as unit axes and the cosine of their usable half-angle: membership is one dot
        # product, no angle wrapping (this runs for every sampled point, every step).
        cos_half = np.cos(np.maximum(self._fov[ok] / 2 - CARVE_EDGE_RAD, 0.0))
        reach = free_to - (self.params.carve_tolerance_m + self.params.carve_tolerance_frac * free_to)
        self._history.append((np.full(n, pose_x), np.full(n, pose_y), np.cos(axis), np.sin(axis),
                              cos_half, free_to, reach))

    def _carved(self, wx: FloatArray, wy: FloatArray) -> npt.NDArray[np.bool_]:
        """Mask of world points that no remembered reading's free cone rules out."""
        keep = np.ones(wx.shape, dtype=bool)
        if self._carvers is None or not len(wx):
            return keep
        ox, oy, ux, uy, cos_half, _, reach = self._carvers
        step = max(1, CARVE_CHUNK // max(1, len(ox)))    # points x cones at a time: memory stays bounded
        for lo in range(0, len(wx), step):
            px, py = wx[lo:lo + step, None], wy[lo:lo + step, None]
            dx = px - ox[None, :]
            dy = py - oy[None, :]
            dist = np.sqrt(dx * dx + dy * dy)
            inside = ((dx * ux[None, :] + dy * uy[None, :]) >= dist * cos_half[None, :]) & (dist < reach[None, :])
            keep[lo:lo + step] = ~inside.any(axis=1)
        return keep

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
        self._remember(pose.x_m, pose.y_m, world_angle, r)
        self._carvers = (tuple(np.concatenate(c) for c in zip(*self._history, strict=True))
                         if self._history else None)
        self.x, self.y = pose.x_m, pose.y_m
        self.known = ~np.isnan(self._range)
        hit = self.known & np.isfinite(self._range)
        idx = np.nonzero(hit)[0]
        ang = (self._angle[idx, None] + self._offsets[idx])[self._offset_valid[idx]]
        rr = np.broadcast_to(self._range[idx, None], (len(idx), self._kmax))[self._offset_valid[idx]]
        ox = np.broadcast_to(self._origin[idx, 0:1], (len(idx), self._kmax))[self._offset_valid[idx]]
        oy = np.broadcast_to(self._origin[idx, 1:2], (len(idx), self._kmax))[self._offset_valid[idx]]
        wx = ox + rr * np.cos(ang)
        wy = oy + rr * np.sin(ang)
        wide = np.broadcast_to(self._wide[idx, None], (len(idx), self._kmax))[self._offset_valid[idx]]
        if self._carvers is not None:
            keep = ~wide | self._carved(wx, wy)
            wx, wy, wide = wx[keep], wy[keep], wide[keep]
        self.pwide = wide      # per point: from a wide sector (spread over its arc, then carved)
        self.px = wx - self.x
        self.py = wy - self.y
        dist = np.hypot(self.px, self.py)
        self.pdist = dist
        self.pbearing = np.arctan2(self.py, self.px)
        near = dist <= self.params.near_range_m
        self.nx, self.ny = self.px[near], self.py[near]
        self.nwide = wide[near]
        self.ndist, self.nbearing = dist[near], self.pbearing[near]
        self._hit_idx = idx

    # ------------------------------------------------------------------ queries
    @property
    def any_wide(self) -> bool:
        """Some beam is a wide sector (its return lies somewhere on an arc)."""
        return bool(np.any(self._wide))

    def beams(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per beam: current (or held) range, world heading of its centre and its field of view."""
        return self._range, self._angle, self._fov

    @property
    def nearest_m(self) -> float:
        return float(self.pdist.min()) if len(self.pdist) else math.inf

    def free_distance(self, headings: FloatArray, *half_widths_m: float) -> list[FloatArray]:
        """Travel along each heading before a body corridor of each half-width meets a near
        point (one array per width; the geometry is shared, so ask for several at once)."""
        return corridor_free(self.nx, self.ny, headings, *half_widths_m)

    def heading_known(self, heading: float) -> bool:
        """Some beam covers this heading and every beam that does has a valid reading."""
        if self._n <= 0:
            return False
        covering = np.abs(_wrap_array(self._angle - heading)) <= self._fov / 2 + 1e-9
        return bool(np.any(covering) and np.all(self.known[covering]))

    def known_free_m(self, heading: float) -> float:
        """How far along this heading some reading vouches that nothing is there.

        A return at range r clears its cone up to r only; beyond it lies the unknown (occluded),
        even where carving has removed the obstacle arc. Recent readings taken from (nearly) here
        count too, which is what lets a sector that now sees a door jamb keep the doorway open.
        """
        if self._n <= 0:
            return 0.0
        covering = np.abs(_wrap_array(self._angle - heading)) <= self._fov / 2 + 1e-9
        if not np.any(covering) or np.any(covering & ~self.known):
            return 0.0
        extent = np.where(np.isfinite(self._range), self._range, self._max_range)[covering]
        back = np.hypot(self._origin[covering, 0] - self.x, self._origin[covering, 1] - self.y)
        best = float((extent - back).max())
        if self._carvers is not None:
            ox, oy, ux, uy, cos_half, free_to, _ = self._carvers
            back_h = np.hypot(ox - self.x, oy - self.y)
            ok = ((ux * math.cos(heading) + uy * math.sin(heading) >= cos_half)
                  & (back_h <= KNOWN_FROM_NEARBY_M))
            if np.any(ok):
                best = max(best, float((free_to[ok] - back_h[ok]).max()))
        return max(0.0, best)

    def path_free_m(self, heading: float, half_width_m: float) -> float:
        """Known-free travel along one heading, with every reading (near or far) finely sampled.

        Limited by the sensors' range and by unknown beams: what the robot cannot see is not free.
        """
        limit = self.known_free_m(heading)
        if limit <= 0.0:
            return 0.0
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
        if self._carvers is not None:
            # carving only ever removes points: carve just the ones in the corridor (a long wide
            # sector is sampled finely, and every sample against every remembered cone is
            # points x cones: 16 000 x 1 000 took 2.4 s in the fuzz rig)
            wide = np.broadcast_to(self._wide[idx][sel][:, None], a.shape).ravel()
            cand = np.nonzero(inside & wide)[0]
            if len(cand):
                inside[cand] = self._carved(qx[cand] + self.x, qy[cand] + self.y)
        if not np.any(inside):
            return limit
        travel = along[inside] - np.sqrt(half_width_m * half_width_m - cross[inside] ** 2)
        return float(min(limit, max(0.0, float(travel.min()))))


CARVE_CHUNK = 262_144     # point-cone pairs per pass of the carving (a few MB of temporaries)


def corridor_free(px: FloatArray, py: FloatArray, headings: FloatArray, *half_widths_m: float) -> list[FloatArray]:
    """Travel along each heading before a corridor of each half-width meets one of the points
    (relative to the rover; one array per width)."""
    if not len(px):
        return [np.full(headings.shape, math.inf) for _ in half_widths_m]
    c, s = np.cos(headings)[:, None], np.sin(headings)[:, None]
    along = px[None, :] * c + py[None, :] * s
    cross2 = (-px[None, :] * s + py[None, :] * c) ** 2
    ahead = along > 0.0
    out = []
    for w in half_widths_m:
        inside = ahead & (cross2 < w * w)
        travel = along - np.sqrt(np.maximum(w * w - cross2, 0.0))
        out.append(np.where(inside, np.maximum(travel, 0.0), math.inf).min(axis=1))
    return out


def nearest_toward(view: RangeView, bearing_rad: float) -> int | None:
    """The nearest point in view within WALL_TRACK_RAD of a bearing (its index in the view's
    near points), or None: the wall a follower's sweep starts from, given the last wall bearing
    (at a meet, the goal's)."""
    if not len(view.nbearing):
        return None
    cand = np.abs(_wrap_array(view.nbearing - bearing_rad)) <= WALL_TRACK_RAD
    if not np.any(cand):
        return None
    return int(np.argmin(np.where(cand, view.ndist, math.inf)))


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
        self.wall_point: tuple[float, float] | None = None   # world frame: where the wall was last seen
        self.squeezing = False
        self.allow_squeeze = True  # the planner turns this off for a while after a stall

    def start(self, side: int, wall_bearing_rad: float) -> None:
        self.side = 1 if side >= 0 else -1
        self.wall_bearing = wall_bearing_rad
        self.wall_point = None
        self.squeezing = False

    def heading(self, view: RangeView, track_wall: bool = True) -> float | None:
        """The heading to drive along, or None when boxed in (turn in place).

        ``track_wall=False`` keeps the wall bearing as it is: while the rover turns on the spot its
        beams sweep across the obstacle and the nearest sampled point hops, which must not move
        the reference the sweep starts from.
        """
        lost: tuple[float, float] | None = None   # the wall's last place, nothing in view standing for it
        if track_wall:
            if self.wall_point is not None:
                # The reference is a place, not a direction: the bearing from here to where the
                # wall was last seen (8 sectors on paper, 1.5 degrees off at the start: with the
                # bearing kept as a direction the rover drove on along it, 25 m away from the
                # block, 187.6 m in all).
                dx, dy = self.wall_point[0] - view.x, self.wall_point[1] - view.y
                if math.hypot(dx, dy) > WALL_POINT_MIN_M:
                    self.wall_bearing = math.atan2(dy, dx)
                lost = (dx, dy) if not len(view.nbearing) else None
            j = nearest_toward(view, self.wall_bearing)
            if j is not None:
                self.wall_bearing = float(view.nbearing[j])
                self.wall_point = (view.x + float(view.nx[j]), view.y + float(view.ny[j]))
        headings: FloatArray = self.wall_bearing + self.side * self._k
        look = self.params.follow_lookahead_m
        roomy_m, tight_m = view.free_distance(headings, self.w_follow, self.w_min)
        if lost is not None:
            # Nothing near in view at all (the wall left behind a corner, or a held reading that
            # was never there): the sweep keeps its margins from the wall's last place too, so the
            # rover goes round it as round a post until something comes into view, instead of
            # driving onto it. (Only then: with other points near, keeping the margin from a
            # place they do not show sent the 8-sector rover in `spiral` the wrong way, a
            # timeout at 140 m where it reaches in 115 m.)
            far_roomy, far_tight = corridor_free(np.array([lost[0]]), np.array([lost[1]]), headings,
                                                 self.w_follow, self.w_min)
            roomy_m, tight_m = np.minimum(roomy_m, far_roomy), np.minimum(tight_m, far_tight)
        roomy, tight = roomy_m >= look, tight_m >= look
        i_roomy = int(np.argmax(roomy)) if np.any(roomy) else None
        i_tight = int(np.argmax(tight)) if np.any(tight) else None
        if i_tight is None:
            self.squeezing = False
            return None
        # A gap the body fits through but the preferred margin does not (a doorway): take it when
        # it opens well before the roomy heading, i.e. it really is a way on the wall's side.
        # Hysteresis: once squeezing, keep at it until the roomy heading is nearly the same one, so
        # that a jittering wall bearing at a gap's mouth cannot flip the choice every tick.
        # Only the tight way exists: take it whatever the stall watchdog said.
        if i_roomy is None:
            self.squeezing = True
            return float(wrap_angle(float(headings[i_tight])))
        lead = (i_roomy - i_tight) * self.params.heading_step_rad
        squeeze = self.allow_squeeze and lead > (SQUEEZE_KEEP_RAD if self.squeezing else SQUEEZE_LEAD_RAD)
        # (while squeezing, the jamb being passed still counts, so the hysteresis holds mid-door)
        behind = self.w_follow if self.squeezing else 0.0
        if squeeze and not np.any(view.nwide) and not self._gap_ahead(view, float(headings[i_tight]), look, behind):
            # Not a gap: only the wall being followed is inside the preferred margin (the rover
            # came closer to it, cutting a corner or leaving and meeting it again). Squeezing
            # here would hold the body at the minimum margin all along the wall (a lidar's
            # follower did: a median 0.16 m off the wall instead of 0.45); turn away from it
            # instead, gently, so the margin comes back within a few metres. Not where wide
            # sectors see the wall: their returns are spread over each sector's arc, so points
            # inside the margin are the spread, not the wall, and that follower already keeps
            # a median 0.5-0.9 m (docs/planners.md).
            # Rounding a lone tip (a wall's end, a block's corner) the tight heading points at
            # the tip, and a veer from it cut the corner (0.19-0.20 m from lidar72's tips on the
            # public suite): there, at least square to the tip, plus the veer, so its distance
            # stops shrinking (no further than the roomy heading). At a gap's mouth the veer
            # still cuts in: the way on is into the gap, past its near jamb.
            self.squeezing = False
            step = self.params.heading_step_rad
            i_square = round(0.5 * math.pi / step)
            if i_tight < i_square and self._lone_tip(view, float(headings[i_square])):
                i_veer = min(i_square + round(VEER_RAD / step), i_roomy)
            else:
                i_veer = i_tight + round(VEER_RAD / step)
            return float(wrap_angle(float(headings[i_veer + int(np.argmax(tight[i_veer:i_roomy + 1]))])))
        self.squeezing = squeeze
        return float(wrap_angle(float(headings[i_tight if squeeze else i_roomy])))

    def _lone_tip(self, view: RangeView, heading_rad: float) -> bool:
        """Nothing but the nearest point's own obstacle near where this heading leads: a step of
        the follow corridor's half width (radius + follow margin) along it brings no point from
        farther than the body's width off the nearest one (across a gap: the far jamb) as close
        as that one. Seen from beside the tip at that half width w, a far jamb g beyond the tip
        comes as close once g <= 2 w: a gap narrower than the follow corridor is a gap, to be
        cut into as before (a 1.5 m door in rooms, on ArduPilot's SITL: with a 0.3 m step its
        jamb counted as a lone tip, and the rover swung wide past the door in two runs of four).
        False with nothing in view."""
        if not len(view.nx):
            return False
        k = int(np.argmin(view.ndist))
        ax, ay = float(view.nx[k]), float(view.ny[k])
        step = self.params.radius_m + self.params.follow_margin_m
        qx, qy = step * math.cos(heading_rad), step * math.sin(heading_rad)
        to_q = np.hypot(view.nx - qx, view.ny - qy)
        apart = np.hypot(view.nx - ax, view.ny - ay) > 2.0 * self.params.radius_m
        return not bool(np.any(apart & (to_q <= to_q[k])))

    def _gap_ahead(self, view: RangeView, heading_rad: float, look_m: float, behind_m: float = 0.0) -> bool:
        """Something on the open side of this heading (away from the wall) inside the preferred
        margin within the lookahead (and ``behind_m`` back: the jamb a squeeze is passing): a gap
        narrower than the preferred corridor, i.e. a doorway or a passage between two obstacles,
        as opposed to one wall the rover is close to."""
        if not len(view.nx):
            return False
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        along = view.nx * c + view.ny * s
        # cross-track, positive away from the wall: the sweep turns from the wall by ``side``
        away = (-view.nx * s + view.ny * c) * self.side
        return bool(np.any((along > -behind_m) & (along < look_m + self.w_follow)
                           & (away > 0.0) & (away < self.w_follow)))


def wide_heading(view: RangeView, params: PlannerParams, heading_rad: float, length_m: float,
                 dist_to_goal_m: float) -> float:
    """The heading nearest ``heading_rad`` (within PASS_TURN_RAD) that passes what is near at the
    follow margin, or as near it as any of them does: driving at a goal or along a known way,
    the straight line grazes whatever corner it passes at the goal corridor's margin (issue 11:
    0.12-0.2 m off block corners in clutter). Each heading's score is the smallest distance from
    its ray to a point ahead of the rover (along ``heading_rad``) and within ``length_m`` of it
    (at most the near range; what lies beyond is for later), capped at radius + follow margin; the heading kept
    is the nearest one scoring within PASS_SLACK_M of the best. Only a pass is widened: where
    the line itself comes within the goal corridor's margin of something (a wall ahead) the
    heading is the planner's to choose, and a doorway on the line stays the way (every heading
    that misses it runs into its wall). Unchanged close to the goal (within PASS_FROM_GOAL_M: it may lie by a wall)."""
    w = params.radius_m + params.follow_margin_m
    if not len(view.nx) or dist_to_goal_m < PASS_FROM_GOAL_M:
        return heading_rad
    # the points within length_m of the rover, whichever way it turns (a window along each
    # heading would favour the heading that turns a corner just out of it). Narrow beams only:
    # a wide sector's points are spread over its arc (the follower's veer leaves them alone
    # too); scored by the spread, an 8-sector rover passed circles' posts at 0.37 m, not 0.61.
    near = (view.ndist <= min(length_m, params.near_range_m)) & ~view.nwide
    # ... and ahead of the rover as it would go now: what is already beside or behind it is passed
    near &= view.nx * math.cos(heading_rad) + view.ny * math.sin(heading_rad) > 0.0
    if not np.any(near):
        return heading_rad
    px, py = view.nx[near], view.ny[near]
    base = float(np.abs(-px * math.sin(heading_rad) + py * math.cos(heading_rad)).min())
    if base < params.radius_m + params.goal_margin_m:
        return heading_rad   # not a pass at all: a planner's decision
    n = round(PASS_TURN_RAD / params.heading_step_rad)
    k = np.arange(-n, n + 1, dtype=np.float64)
    offsets = k[np.argsort(np.abs(k), kind="stable")] * params.heading_step_rad  # 0, -1, +1, -2, ...
    h = heading_rad + offsets
    c, s = np.cos(h)[:, None], np.sin(h)[:, None]
    along = px[None, :] * c + py[None, :] * s
    cross = np.abs(-px[None, :] * s + py[None, :] * c)
    # each point's distance from the heading's ray: a heading that turns a point to abeam or
    # behind passes it where the rover is now, no farther
    ray = np.where(along > 0.0, cross, view.ndist[near][None, :])
    score = np.minimum(ray.min(axis=1), w)
    best = float(score.max())
    if score[0] >= best - PASS_SLACK_M:
        return heading_rad   # already the widest
    return float(heading_rad + offsets[int(np.argmax(score >= best - PASS_SLACK_M))])


def drive(view: RangeView, params: PlannerParams, yaw_rad: float, heading_rad: float | None,
          dist_to_goal_m: float | None = None, turn_sign: float = 0.0) -> tuple[float, float]:
    """(speed, yaw rate) that turns toward the heading and never outruns the free space ahead.

    ``turn_sign`` (the sign of the last turn) keeps a near-reversal turning the same way, so
    that a target wobbling around 180 degrees behind cannot flip the turn every tick. A car
    (``params.car``) is driven by the view's :class:`~rover_iba.planners.car_drive.CarDriver`:
    arcs it can make, a three-point turn where the forward arc is blocked.
    """
    if view.car is not None:
        return view.car.drive(view, yaw_rad, heading_rad, dist_to_goal_m, turn_sign)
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
    ahead = min(float(view.free_distance(np.array([yaw_rad]), params.radius_m + params.min_margin_m)[0][0]),
                view.known_free_m(yaw_rad) - params.radius_m)
    speed = min(speed, math.sqrt(2.0 * params.max_decel_mps2 * max(0.0, ahead - 0.05)))
    if dist_to_goal_m is not None:
        speed = min(speed, math.sqrt(2.0 * 0.5 * params.max_decel_mps2 * max(0.0, dist_to_goal_m)) + 0.05)
    speed = max(0.0, speed)
    if params.setpoint_lifetime_s > 0.0 and speed > 0.0 and len(view.px):
        # safe to run until the autopilot's timeout along its own curve (rover_iba/setpoint_safety.py)
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        body = np.column_stack((view.px * c + view.py * s, -view.px * s + view.py * c))
        speed, yaw_rate, _ = bounded_speed(speed, yaw_rate, body, params.setpoint_lifetime_s,
                                           params.radius_m + params.min_margin_m, params.max_decel_mps2)
    return speed, yaw_rate


class LoopWatch:
    """Notices the follower repeating itself: back where it has been, heading the same way.

    It lays a breadcrumb every CRUMB_SPACING_M of following (from REFERENCE_AFTER_M on, once the
    follower has settled) and reports a circuit when the rover passes within ``loop_radius_m``
    of a crumb at least MIN_CIRCUIT_M of travel old with a heading within CRUMB_HEADING_RAD. A
    reactive follower's path round an obstacle varies a little from lap to lap (it may take a
    gap on one lap and not the next), so any earlier point counts, not only the first.
    """

    REFERENCE_AFTER_M = 2.0
    CRUMB_SPACING_M = 0.5
    MIN_CIRCUIT_M = 5.0
    CRUMB_HEADING_RAD = math.radians(60.0)

    def __init__(self, params: PlannerParams) -> None:
        self.radius = params.loop_radius_m
        self.start(Point2D(0.0, 0.0))

    def start(self, at: Point2D) -> None:
        self.travel_m = 0.0
        self._crumbs = np.zeros((0, 4))  # x, y, heading, travel
        self._next_crumb_m = self.REFERENCE_AFTER_M
        self.circuit_start_m = 0.0       # travel (since start) at the crumb a circuit closed on
        self.circuit_m = 0.0             # length of that circuit

    def circuit_points(self) -> FloatArray:
        """The breadcrumbs of the circuit that closed last (x, y rows), in order."""
        return self.circuit_crumbs()[:, :2]

    def circuit_crumbs(self) -> FloatArray:
        """The same with the follower's travel at each (x, y, heading, travel rows)."""
        c = self._crumbs
        return c[c[:, 3] >= self.circuit_start_m - 1e-9] if len(c) else np.zeros((0, 4))

    def update(self, at: Point2D, yaw_rad: float, moved_m: float) -> bool:
        """True when this step closes a circuit (see the class docstring)."""
        self.travel_m += moved_m
        crumbs = self._crumbs
        if len(crumbs):
            old = crumbs[:, 3] <= self.travel_m - self.MIN_CIRCUIT_M
            near = np.hypot(crumbs[:, 0] - at.x_m, crumbs[:, 1] - at.y_m) < self.radius
            same_way = np.abs(_wrap_array(crumbs[:, 2] - yaw_rad)) < self.CRUMB_HEADING_RAD
            hit = np.nonzero(old & near & same_way)[0]
            if len(hit):
                self.circuit_start_m = float(crumbs[hit[0], 3])
                self.circuit_m = self.travel_m - self.circuit_start_m
                return True
        if self.travel_m >= self._next_crumb_m:
            self._crumbs = np.vstack([crumbs, [at.x_m, at.y_m, yaw_rad, self.travel_m]])
            self._next_crumb_m = self.travel_m + self.CRUMB_SPACING_M
        return False
