"""Planar geometry on numpy arrays: ray casting, clearance and polygon checks.

One implementation serves the offline benchmark, the SITL's sensors and collision checks, the
world loader and the shortest-path reference, so that they can never disagree about where a
wall is. Solids are simple polygons and circles; an optional boundary polygon makes everything
outside it solid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from rover_iba.types import FloatArray

_EPS = 1e-12
POINTS_AT_ONCE = 4096   # points_clearance: points x segments arrays this many points at a time


def polygon_signed_area(points: FloatArray) -> float:
    """Shoelace area; positive when the vertices run counter-clockwise in (x, y)."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _orient(a: FloatArray, b: FloatArray, c: FloatArray) -> float:
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def _on_segment(a: FloatArray, b: FloatArray, p: FloatArray) -> bool:
    return bool(min(a[0], b[0]) - 1e-12 <= p[0] <= max(a[0], b[0]) + 1e-12
                and min(a[1], b[1]) - 1e-12 <= p[1] <= max(a[1], b[1]) + 1e-12)


def segments_intersect(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray) -> bool:
    """Closed segments ab and cd share at least one point."""
    o1, o2, o3, o4 = _orient(a, b, c), _orient(a, b, d), _orient(c, d, a), _orient(c, d, b)
    if ((o1 > 0 > o2) or (o1 < 0 < o2)) and ((o3 > 0 > o4) or (o3 < 0 < o4)):
        return True
    return ((abs(o1) <= 1e-12 and _on_segment(a, b, c)) or (abs(o2) <= 1e-12 and _on_segment(a, b, d))
            or (abs(o3) <= 1e-12 and _on_segment(c, d, a))
            or (abs(o4) <= 1e-12 and _on_segment(c, d, b)))


def polygon_is_simple(points: FloatArray) -> bool:
    """True when no two non-adjacent edges touch and no edge has zero length."""
    n = len(points)
    if n < 3 or abs(polygon_signed_area(points)) < 1e-9:
        return False
    for i in range(n):
        if np.allclose(points[i], points[(i + 1) % n]):
            return False
    for i in range(n):
        a, b = points[i], points[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or j == (i + 1) % n:
                continue
            if segments_intersect(a, b, points[j], points[(j + 1) % n]):
                return False
    return True


def point_in_polygon(x: float, y: float, points: FloatArray) -> bool:
    """Even-odd rule; points on the boundary may go either way."""
    xs, ys = points[:, 0], points[:, 1]
    xn, yn = np.roll(xs, -1), np.roll(ys, -1)
    crosses = (ys > y) != (yn > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = xs + (y - ys) * (xn - xs) / (yn - ys)
    return bool(np.count_nonzero(crosses & (x < x_at)) % 2 == 1)


def point_segment_distance(px: FloatArray, py: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from each point (px[i], py[i]) to each segment a[j]-b[j]: shape (points, segs)."""
    ex = (b[:, 0] - a[:, 0])[None, :]
    ey = (b[:, 1] - a[:, 1])[None, :]
    wx = px[:, None] - a[None, :, 0]
    wy = py[:, None] - a[None, :, 1]
    length2 = ex * ex + ey * ey
    t = np.clip((wx * ex + wy * ey) / np.maximum(length2, _EPS), 0.0, 1.0)
    dx = wx - t * ex
    dy = wy - t * ey
    result: FloatArray = np.sqrt(dx * dx + dy * dy)
    return result


class Solids:
    """Precomputed arrays for fast queries against a fixed set of solids.

    ``polygons`` are obstacles (solid inside); ``boundary`` (optional) is solid outside.
    """

    def __init__(
        self,
        polygons: Sequence[FloatArray],
        circles: Sequence[tuple[float, float, float]],
        boundary: FloatArray | None = None,
    ) -> None:
        self.polygons = [np.asarray(p, dtype=np.float64) for p in polygons]
        self.boundary = None if boundary is None else np.asarray(boundary, dtype=np.float64)
        rings = [*self.polygons, *([] if self.boundary is None else [self.boundary])]
        if rings:
            self.seg_a = np.concatenate(rings)
            self.seg_b = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
            self.seg_poly = np.concatenate(
                [np.full(len(r), i, dtype=np.int64) for i, r in enumerate(rings)])
        else:
            self.seg_a = np.zeros((0, 2))
            self.seg_b = np.zeros((0, 2))
            self.seg_poly = np.zeros(0, dtype=np.int64)
        self.n_rings = len(rings)
        self.circle_c = np.array([[c[0], c[1]] for c in circles], dtype=np.float64).reshape(-1, 2)
        self.circle_r = np.array([c[2] for c in circles], dtype=np.float64)
        self._seg_e = self.seg_b - self.seg_a
        self._seg_lo = np.minimum(self.seg_a, self.seg_b)
        self._seg_hi = np.maximum(self.seg_a, self.seg_b)

    # ------------------------------------------------------------------ ray casting
    def ray_cast(self, x: float, y: float, angles_rad: FloatArray, max_range_m: float) -> FloatArray:
        """Distance along each world heading to the first solid; ``inf`` beyond max_range_m."""
        dx = np.cos(angles_rad)
        dy = np.sin(angles_rad)
        best = np.full(angles_rad.shape, np.inf)
        if len(self.seg_a):
            # only the segments whose bounding box comes within range can be hit
            gap_x = np.maximum(0.0, np.maximum(self._seg_lo[:, 0] - x, x - self._seg_hi[:, 0]))
            gap_y = np.maximum(0.0, np.maximum(self._seg_lo[:, 1] - y, y - self._seg_hi[:, 1]))
            near = gap_x * gap_x + gap_y * gap_y <= max_range_m * max_range_m
            e, a = self._seg_e[near], self.seg_a[near]
            ex = e[None, :, 0]
            ey = e[None, :, 1]
            ax = a[None, :, 0] - x
            ay = a[None, :, 1] - y
            ddx = dx[:, None]
            ddy = dy[:, None]
            denom = ddx * ey - ddy * ex
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (ax * ey - ay * ex) / denom
                u = (ax * ddy - ay * ddx) / denom
            hit = (np.abs(denom) > _EPS) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
            t = np.where(hit, t, np.inf)
            if t.shape[1]:
                best = np.minimum(best, t.min(axis=1))
        if len(self.circle_r):
            ox = x - self.circle_c[None, :, 0]
            oy = y - self.circle_c[None, :, 1]
            b = dx[:, None] * ox + dy[:, None] * oy
            c = ox * ox + oy * oy - self.circle_r[None, :] ** 2
            disc = b * b - c
            root = np.sqrt(np.maximum(disc, 0.0))
            t1 = -b - root
            t2 = -b + root
            t = np.where(t1 >= 0.0, t1, np.where(t2 >= 0.0, 0.0, np.inf))
            t = np.where(disc >= 0.0, t, np.inf)
            best = np.minimum(best, t.min(axis=1))
        result: FloatArray = np.where(best <= max_range_m, best, np.inf)
        return result

    # ------------------------------------------------------------------ clearance
    def inside_solid(self, x: float, y: float) -> bool:
        """The point lies inside an obstacle or outside the boundary (even-odd rule per ring,
        all rings in one vectorised pass: this runs on every simulation sub-step)."""
        if len(self.circle_r) and bool(np.any(np.hypot(self.circle_c[:, 0] - x,
                                                       self.circle_c[:, 1] - y) < self.circle_r)):
            return True
        if not self.n_rings:
            return False
        ay, by = self.seg_a[:, 1], self.seg_b[:, 1]
        straddles = (ay > y) != (by > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = self.seg_a[:, 0] + (y - ay) * self._seg_e[:, 0] / self._seg_e[:, 1]
        crossings = np.bincount(self.seg_poly[straddles & (x < x_at)], minlength=self.n_rings)
        inside = crossings % 2 == 1
        if bool(np.any(inside[: len(self.polygons)])):
            return True
        return self.boundary is not None and not bool(inside[-1])

    def surface_distance(self, x: float, y: float) -> float:
        """Unsigned distance from the point to the nearest solid surface."""
        best = math.inf
        if len(self.seg_a):
            d = point_segment_distance(np.array([x]), np.array([y]), self.seg_a, self.seg_b)
            best = float(d.min())
        if len(self.circle_r):
            dc = np.abs(np.hypot(self.circle_c[:, 0] - x, self.circle_c[:, 1] - y) - self.circle_r)
            best = min(best, float(dc.min()))
        return best

    def clearance(self, x: float, y: float) -> float:
        """Signed distance to the nearest solid: negative inside a solid."""
        d = self.surface_distance(x, y)
        return -d if self.inside_solid(x, y) else d

    def segment_clearance(self, p: FloatArray, q: FloatArray) -> float:
        """Smallest distance from any point of segment pq to a solid surface (0 if it crosses).

        Assumes p itself is in free space; used for exact visibility tests of a disc robot.
        """
        best = math.inf
        if len(self.seg_a):
            a, b = self.seg_a, self.seg_b
            # Distance between two segments: zero if they cross, else the least endpoint distance.
            d1 = point_segment_distance(np.array([p[0], q[0]]), np.array([p[1], q[1]]), a, b).min(axis=0)
            pq = np.array([p]), np.array([q])
            d2 = point_segment_distance(a[:, 0], a[:, 1], pq[0], pq[1])[:, 0]
            d3 = point_segment_distance(b[:, 0], b[:, 1], pq[0], pq[1])[:, 0]
            dist = np.minimum(d1, np.minimum(d2, d3))
            ex, ey = q[0] - p[0], q[1] - p[1]
            o1 = ex * (a[:, 1] - p[1]) - ey * (a[:, 0] - p[0])
            o2 = ex * (b[:, 1] - p[1]) - ey * (b[:, 0] - p[0])
            fx, fy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
            o3 = fx * (p[1] - a[:, 1]) - fy * (p[0] - a[:, 0])
            o4 = fx * (q[1] - a[:, 1]) - fy * (q[0] - a[:, 0])
            crossing = (o1 * o2 < 0) & (o3 * o4 < 0)
            dist = np.where(crossing, 0.0, dist)
            best = float(dist.min())
        if len(self.circle_r):
            c = self.circle_c
            d = point_segment_distance(c[:, 0], c[:, 1], np.array([p]), np.array([q]))[:, 0]
            best = min(best, float(np.maximum(d - self.circle_r, 0.0).min()))
        return best


def box_point_distance(lx: FloatArray, ly: FloatArray, front_m: float, rear_m: float,
                       half_width_m: float) -> FloatArray:
    """Distance from points in a body frame (x forward, y right) to the rectangle
    ``-rear_m <= x <= front_m, |y| <= half_width_m``; 0 inside."""
    dx = np.maximum(np.maximum(lx - front_m, -rear_m - lx), 0.0)
    dy = np.maximum(np.abs(ly) - half_width_m, 0.0)
    result: FloatArray = np.hypot(dx, dy)
    return result


def box_corners(x: float, y: float, yaw: float, front_m: float, rear_m: float, half_width_m: float) -> FloatArray:
    """The rectangle's four corners in the world (counter-clockwise in the body frame)."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[front_m, half_width_m], [front_m, -half_width_m], [-rear_m, -half_width_m],
                      [-rear_m, half_width_m]])
    return np.column_stack((x + local[:, 0] * c - local[:, 1] * s, y + local[:, 0] * s + local[:, 1] * c))


def _segments_cross_box(ax: FloatArray, ay: FloatArray, bx: FloatArray, by: FloatArray, x0: float, x1: float,
                        hw: float) -> npt.NDArray[np.bool_]:
    """Per segment (body frame): some part of it lies inside the box (Liang-Barsky clipping)."""
    dx, dy = bx - ax, by - ay
    t0 = np.zeros_like(ax)
    t1 = np.ones_like(ax)
    ok = np.ones(ax.shape, dtype=bool)
    for p, q in ((-dx, ax - x0), (dx, x1 - ax), (-dy, ay + hw), (dy, hw - ay)):
        parallel = np.abs(p) < 1e-15
        ok &= ~(parallel & (q < 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(parallel, 0.0, q / np.where(parallel, 1.0, p))
        t0 = np.where(~parallel & (p < 0.0), np.maximum(t0, r), t0)
        t1 = np.where(~parallel & (p > 0.0), np.minimum(t1, r), t1)
    result: npt.NDArray[np.bool_] = ok & (t0 <= t1)
    return result


def box_clearance(solids: Solids, x: float, y: float, yaw: float, front_m: float, rear_m: float,
                  half_width_m: float) -> float:
    """Gap between a rectangular body at a pose and the nearest solid; negative when they overlap
    (then minus the depth of the body's centre inside, or a tiny negative at a grazing overlap)."""
    c, s = math.cos(yaw), math.sin(yaw)
    ahead = 0.5 * (front_m - rear_m)
    cx, cy = x + ahead * c, y + ahead * s
    if solids.inside_solid(cx, cy):
        return min(-1e-9, -solids.surface_distance(cx, cy))
    best = math.inf
    if len(solids.seg_a):
        a, b = solids.seg_a, solids.seg_b

        def local(p: FloatArray) -> tuple[FloatArray, FloatArray]:
            dx, dy = p[:, 0] - x, p[:, 1] - y
            return dx * c + dy * s, -dx * s + dy * c

        ax, ay = local(a)
        bx, by = local(b)
        if bool(np.any(_segments_cross_box(ax, ay, bx, by, -rear_m, front_m, half_width_m))):
            return -1e-9
        best = float(box_point_distance(ax, ay, front_m, rear_m, half_width_m).min())
        corners = box_corners(x, y, yaw, front_m, rear_m, half_width_m)
        best = min(best, float(point_segment_distance(corners[:, 0], corners[:, 1], a, b).min()))
    if len(solids.circle_r):
        dx, dy = solids.circle_c[:, 0] - x, solids.circle_c[:, 1] - y
        d = box_point_distance(dx * c + dy * s, -dx * s + dy * c, front_m, rear_m, half_width_m) - solids.circle_r
        dmin = float(d.min())
        if dmin < 0.0:
            return min(-1e-9, dmin)
        best = min(best, dmin)
    return best


def points_clearance(solids: Solids, xy: FloatArray) -> FloatArray:
    """Signed clearance of many points at once (negative inside a solid), like
    :meth:`Solids.clearance`; POINTS_AT_ONCE points at a time (points x segments arrays)."""
    if len(xy) > POINTS_AT_ONCE:
        return np.concatenate([points_clearance(solids, xy[k:k + POINTS_AT_ONCE])
                               for k in range(0, len(xy), POINTS_AT_ONCE)])
    n = len(xy)
    px, py = xy[:, 0], xy[:, 1]
    best = np.full(n, np.inf)
    inside = np.zeros(n, dtype=bool)
    if len(solids.seg_a):
        a, b = solids.seg_a, solids.seg_b
        best = point_segment_distance(px, py, a, b).min(axis=1)
        ay, by = a[None, :, 1], b[None, :, 1]
        crosses = (ay > py[:, None]) != (by > py[:, None])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = a[None, :, 0] + (py[:, None] - ay) * (b[None, :, 0] - a[None, :, 0]) / (by - ay)
        hits = (crosses & (px[:, None] < x_at)).astype(np.int64)
        starts = np.flatnonzero(np.r_[True, np.diff(solids.seg_poly) != 0])
        odd = np.add.reduceat(hits, starts, axis=1) % 2 == 1
        n_obstacle_rings = len(solids.polygons)
        inside |= odd[:, :n_obstacle_rings].any(axis=1)
        if solids.boundary is not None:
            inside |= ~odd[:, n_obstacle_rings]
    if len(solids.circle_r):
        dc = np.hypot(px[:, None] - solids.circle_c[None, :, 0],
                      py[:, None] - solids.circle_c[None, :, 1]) - solids.circle_r[None, :]
        best = np.minimum(best, np.abs(dc).min(axis=1))
        inside |= (dc < 0.0).any(axis=1)
    result: FloatArray = np.where(inside, -best, best)
    return result
