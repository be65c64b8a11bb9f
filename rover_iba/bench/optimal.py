"""Reference shortest paths for a disc robot that knows the whole map.

The benchmark scores each planner's path against the shortest collision-free path of the robot's
disc. That path is found on a *reduced visibility graph* in configuration space:

* Growing every solid by the robot radius R turns the disc into a point (the configuration-space
  obstacles of Lozano-Pérez & Wesley, "An algorithm for planning collision-free paths among
  polyhedral obstacles", CACM 22(10), 1979). A grown polygon is the polygon with its edges
  offset by R and its convex corners rounded by arcs of radius R; a grown circle has radius r+R.
  The boundary (solid outside) is treated the same way: its reflex vertices are the convex
  corners of the outside solid.
* Among polygonal obstacles, a shortest path is a polyline that bends only at convex obstacle
  vertices, and every segment lies on a line that supports the obstacle at each end where it
  touches one (ibid.; Latombe, *Robot Motion Planning*, Kluwer 1991, ch. 4, "reduced visibility
  graph"). Segments between supporting points that stay clear of all solids by R are the edges;
  Dijkstra's algorithm (Dijkstra, Numerische Mathematik 1, 1959) finds the shortest route.

Arcs are replaced by *circumscribed* polylines: a corner that turns by an angle a is covered by
k tangent segments, with k large enough that each segment turns at most 15 degrees and that no
vertex sits more than ``BULGE_M`` = 1 mm outside the true arc (vertex radius
(R + 1e-6 m) / cos(a / 2k)). The polylines contain the true grown solids, and every edge is also
checked against the real solids, so every path found is truly collision-free. They lie inside the
solids grown by R + 1 mm, so the length found is at most the optimum for a robot 1 mm larger,
L*(R + 1 mm), which exceeds L*(R) by about 1 mm times the path's total turning in radians (the
derivative of an optimal path's length with respect to the growth radius is its total turning).
In practice that is a few millimetres: against a far finer approximation (0.02 mm, 3 deg),
no suite world's length changes by more than 9 mm (spiral), 0.011 %. The tests check closed-form
detours round a square, a circle and a reflex corner. The flip side: a passage less than about
2 mm wider than the robot may be reported closed.

Free points (start, goal) carry no supporting-line condition. Performance: candidate edges are
first filtered by the supporting-line test for all node pairs at once, then the survivors are
checked against every solid edge and circle in batches (numpy), so a 40-obstacle world takes a
fraction of a second.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
import numpy.typing as npt

from rover_iba.geometry import Solids, point_segment_distance, points_clearance, polygon_signed_area
from rover_iba.types import FloatArray
from rover_iba.world import World

BoolArray = npt.NDArray[np.bool_]

ARC_STEP_DEG = 15.0      # largest turn covered by one circumscribed segment
BULGE_M = 1e-3           # largest distance of a polyline vertex outside the true arc
OFFSET_EPS_M = 1e-6      # nodes sit this much outside the grown solids
CLEARANCE_TOL_M = 1e-9   # an edge is valid when its clearance >= radius - this
_SUPPORT_TOL = 1e-9      # relative tolerance of the supporting-line test
_EDGE_BATCH = 2048       # candidate edges checked per numpy batch
_ROW_BATCH = 256         # node rows per batch of the supporting-line test


class _NodeSet:
    """Graph nodes: position and the unit tangents of the grown boundary arriving and leaving.

    ``free`` marks start and goal, which need no supporting-line condition.
    """

    def __init__(self) -> None:
        self._xy: list[FloatArray] = []
        self._d_in: list[FloatArray] = []
        self._d_out: list[FloatArray] = []
        self._free: list[BoolArray] = []

    def add_free(self, x: float, y: float) -> None:
        self._xy.append(np.array([[x, y]]))
        self._d_in.append(np.zeros((1, 2)))
        self._d_out.append(np.zeros((1, 2)))
        self._free.append(np.array([True]))

    def add_arc(self, cx: float, cy: float, rho: float, phi0: float, turn: float) -> None:
        """Circumscribed polyline of the arc of radius rho around (cx, cy).

        The arc runs counter-clockwise in (x, y) from outward normal angle phi0 through ``turn``
        radians; the solid lies on the left of the direction of travel.
        """
        max_half = min(math.radians(ARC_STEP_DEG), 2.0 * math.acos(rho / (rho + BULGE_M))) / 2.0
        k = max(1, math.ceil(turn / (2.0 * max_half) - 1e-9))
        half = turn / (2 * k)
        phis = phi0 + (np.arange(k) + 0.5) * 2 * half
        r = rho / math.cos(half)
        self._xy.append(np.column_stack([cx + r * np.cos(phis), cy + r * np.sin(phis)]))
        self._d_in.append(np.column_stack([-np.sin(phis - half), np.cos(phis - half)]))
        self._d_out.append(np.column_stack([-np.sin(phis + half), np.cos(phis + half)]))
        self._free.append(np.zeros(k, dtype=bool))

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        return (np.concatenate(self._xy), np.concatenate(self._d_in),
                np.concatenate(self._d_out), np.concatenate(self._free))


def _add_ring_corners(nodes: _NodeSet, ring: FloatArray, rho: float) -> None:
    """Arc nodes at every vertex where the solid (on the left of travel) is convex."""
    prev = np.roll(ring, 1, axis=0)
    nxt = np.roll(ring, -1, axis=0)
    e_prev = ring - prev
    e_next = nxt - ring
    cross = e_prev[:, 0] * e_next[:, 1] - e_prev[:, 1] * e_next[:, 0]
    dot = np.einsum("ij,ij->i", e_prev, e_next)
    for i in np.flatnonzero(cross > 0.0):
        turn = math.atan2(float(cross[i]), float(dot[i]))
        if turn <= 1e-9:
            continue
        phi0 = math.atan2(-float(e_prev[i, 0]), float(e_prev[i, 1]))  # right normal of e_prev
        nodes.add_arc(float(ring[i, 0]), float(ring[i, 1]), rho, phi0, turn)


def _build_nodes(world: World, radius_m: float) -> tuple[FloatArray, FloatArray, FloatArray,
                                                           BoolArray]:
    nodes = _NodeSet()
    nodes.add_free(world.start.x_m, world.start.y_m)
    nodes.add_free(world.goal.x_m, world.goal.y_m)
    rho = radius_m + OFFSET_EPS_M
    solids = world.solids
    for poly in solids.polygons:
        ccw = poly if polygon_signed_area(poly) > 0 else poly[::-1]
        _add_ring_corners(nodes, ccw, rho)
    if solids.boundary is not None:
        b = solids.boundary
        cw = b if polygon_signed_area(b) < 0 else b[::-1]  # solid (outside) on the left
        _add_ring_corners(nodes, cw, rho)
    for (cx, cy), r in zip(solids.circle_c, solids.circle_r, strict=True):
        nodes.add_arc(float(cx), float(cy), float(r) + rho, 0.0, math.tau)
    return nodes.arrays()


def segments_clearance(solids: Solids, p: FloatArray, q: FloatArray) -> FloatArray:
    """``Solids.segment_clearance`` for many segments p[i]-q[i] at once (shape (k,))."""
    k = len(p)
    best = np.full(k, np.inf)
    if len(solids.seg_a):
        a, b = solids.seg_a, solids.seg_b
        # Least endpoint-to-segment distance in both directions; zero where they properly cross.
        dist = np.minimum(point_segment_distance(p[:, 0], p[:, 1], a, b),
                          point_segment_distance(q[:, 0], q[:, 1], a, b))
        dist = np.minimum(dist, point_segment_distance(a[:, 0], a[:, 1], p, q).T)
        dist = np.minimum(dist, point_segment_distance(b[:, 0], b[:, 1], p, q).T)
        ex = (q[:, 0] - p[:, 0])[:, None]
        ey = (q[:, 1] - p[:, 1])[:, None]
        px, py = p[:, 0][:, None], p[:, 1][:, None]
        qx, qy = q[:, 0][:, None], q[:, 1][:, None]
        o1 = ex * (a[None, :, 1] - py) - ey * (a[None, :, 0] - px)
        o2 = ex * (b[None, :, 1] - py) - ey * (b[None, :, 0] - px)
        fx = (b[:, 0] - a[:, 0])[None, :]
        fy = (b[:, 1] - a[:, 1])[None, :]
        o3 = fx * (py - a[None, :, 1]) - fy * (px - a[None, :, 0])
        o4 = fx * (qy - a[None, :, 1]) - fy * (qx - a[None, :, 0])
        crossing = (o1 * o2 < 0.0) & (o3 * o4 < 0.0)
        best = np.where(crossing, 0.0, dist).min(axis=1)
    if len(solids.circle_r):
        c = solids.circle_c
        d = point_segment_distance(c[:, 0], c[:, 1], p, q).T - solids.circle_r[None, :]
        best = np.minimum(best, np.maximum(d, 0.0).min(axis=1))
    return best


def _supports(wx: FloatArray, wy: FloatArray, d_in: FloatArray, d_out: FloatArray,
              free: BoolArray) -> BoolArray:
    """The line along (wx, wy) through a node leaves both its boundary neighbours on one side.

    The neighbours lie behind the node along d_in and ahead of it along d_out.
    """
    s_prev = wy * d_in[..., 0] - wx * d_in[..., 1]
    s_next = wx * d_out[..., 1] - wy * d_out[..., 0]
    ok: BoolArray = free | (s_prev * s_next >= -_SUPPORT_TOL * (wx * wx + wy * wy))
    return ok


def _candidate_edges(xy: FloatArray, d_in: FloatArray, d_out: FloatArray,
                     free: BoolArray) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Node pairs i < j whose line supports the grown solid at both ends (or ends are free)."""
    n = len(xy)
    rows: list[npt.NDArray[np.int64]] = []
    cols: list[npt.NDArray[np.int64]] = []
    for lo in range(0, n - 1, _ROW_BATCH):
        hi = min(n, lo + _ROW_BATCH)
        j0 = lo + 1                                 # only pairs with j > i are needed
        wx = xy[None, j0:, 0] - xy[lo:hi, 0, None]  # (rows, columns): from node i to node j
        wy = xy[None, j0:, 1] - xy[lo:hi, 1, None]
        ok = _supports(wx, wy, d_in[lo:hi, None, :], d_out[lo:hi, None, :], free[lo:hi, None])
        ok &= _supports(wx, wy, d_in[None, j0:, :], d_out[None, j0:, :], free[None, j0:])
        ok &= np.arange(j0, n)[None, :] > np.arange(lo, hi)[:, None]
        r, c = np.nonzero(ok)
        rows.append(r.astype(np.int64) + lo)
        cols.append(c.astype(np.int64) + j0)
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(rows), np.concatenate(cols)


def _dijkstra(n: int, i: npt.NDArray[np.int64], j: npt.NDArray[np.int64], w: FloatArray,
              source: int, target: int) -> tuple[float, list[int]] | None:
    adjacency: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for a, b, length in zip(i.tolist(), j.tolist(), w.tolist(), strict=True):
        adjacency[a].append((b, length))
        adjacency[b].append((a, length))
    dist = [math.inf] * n
    parent = [-1] * n
    dist[source] = 0.0
    heap: list[tuple[float, int]] = [(0.0, source)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        if u == target:
            break
        for v, length in adjacency[u]:
            nd = d + length
            if nd < dist[v]:
                dist[v] = nd
                parent[v] = u
                heapq.heappush(heap, (nd, v))
    if math.isinf(dist[target]):
        return None
    route = [target]
    while route[-1] != source:
        route.append(parent[route[-1]])
    return dist[target], route[::-1]


def shortest_path(world: World, radius_m: float) -> tuple[float, list[tuple[float, float]]] | None:
    """Length (m) and waypoints of the shortest collision-free path for a disc of radius_m.

    ``None`` when no such path exists, including when the start or the goal itself is closer
    than radius_m to a solid. The length overestimates the true optimum slightly (see the
    module docstring: well under 1 %).
    """
    return _solve(world, radius_m, tangents_only=True)


def _solve(world: World, radius_m: float,
           tangents_only: bool) -> tuple[float, list[tuple[float, float]]] | None:
    """``tangents_only=False`` tests every node pair (slow; the tests' cross-check)."""
    if not radius_m >= 0.0 or not math.isfinite(radius_m):
        raise ValueError(f"radius_m must be a finite non-negative number, got {radius_m!r}")
    solids = world.solids
    xy, d_in, d_out, free = _build_nodes(world, radius_m)
    clearance = points_clearance(solids, xy)
    if clearance[0] < radius_m - CLEARANCE_TOL_M or clearance[1] < radius_m - CLEARANCE_TOL_M:
        return None
    keep = np.flatnonzero(clearance >= radius_m - CLEARANCE_TOL_M)  # start, goal stay 0 and 1
    xy, d_in, d_out, free = xy[keep], d_in[keep], d_out[keep], free[keep]
    if not tangents_only:
        free = np.ones(len(xy), dtype=bool)

    ci, cj = _candidate_edges(xy, d_in, d_out, free)
    valid = np.zeros(len(ci), dtype=bool)
    for lo in range(0, len(ci), _EDGE_BATCH):
        sl = slice(lo, lo + _EDGE_BATCH)
        valid[sl] = segments_clearance(solids, xy[ci[sl]], xy[cj[sl]]) >= radius_m - CLEARANCE_TOL_M
    ci, cj = ci[valid], cj[valid]
    lengths: FloatArray = np.hypot(*(xy[cj] - xy[ci]).T)
    found = _dijkstra(len(xy), ci, cj, lengths, 0, 1)
    if found is None:
        return None
    length, route = found
    return length, [(float(xy[k, 0]), float(xy[k, 1])) for k in route]


def is_reachable(world: World, radius_m: float) -> bool:
    """Whether a disc of radius_m can travel from the start to the goal (whole map known)."""
    return shortest_path(world, radius_m) is not None
