"""The narrowest gap of a world: the clearance target's condition (issue 11, section 4).

A rover can keep a clearance ``c`` everywhere only where every passage it might use is at least
``2 × (radius + c)`` wide. The benchmark holds IBA to its clearance target on the worlds whose
narrowest gap allows it, so it needs the gap of each world, measured from the map alone.

The gap is the shortest free-space distance between two solid surfaces that do not touch: over
every pair of edges (polygon sides, the boundary's sides, and each circle as a 32-sided polygon
circumscribing it, so a gap next to a circle is measured up to 0.5 % of its radius short), the
distance between the two segments, kept where the segment joining their closest points runs
through free space (no surface meets it between its ends, its midpoint outside every solid).
That drops a block's opposite faces (joined through the block) and edges that touch (distance
0: adjacent sides, obstacles drawn overlapping); it keeps a U's inner width, a doorway, a block
beside the boundary, and a notch in one polygon.
"""

from __future__ import annotations

import math

import numpy as np

from rover_iba.geometry import Solids
from rover_iba.types import FloatArray
from rover_iba.world import CircleObstacle, PolygonObstacle, World

CIRCLE_SIDES = 32
TOUCH_M = 1e-6      # closer than this, two edges touch: one solid, not a gap
JOIN_END = 1e-3    # the share of a join at each end that touches its own edges
PAIRS_PER_BLOCK = 500_000


def _rings(world: World) -> tuple[list[FloatArray], FloatArray | None]:
    rings: list[FloatArray] = []
    for o in world.obstacles:
        if isinstance(o, PolygonObstacle):
            rings.append(o.as_array())
        elif isinstance(o, CircleObstacle):
            # circumscribed: its sides lie outside the circle, so no gap is measured too wide
            k = np.arange(CIRCLE_SIDES) * (math.tau / CIRCLE_SIDES)
            r = o.radius_m / math.cos(math.pi / CIRCLE_SIDES)
            rings.append(np.column_stack((o.center_x_m + r * np.cos(k), o.center_y_m + r * np.sin(k))))
    boundary = None if world.boundary is None else np.array(world.boundary, dtype=np.float64)
    return rings, boundary


def _closest_to_segment(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """The point of each segment ab nearest to each p (all arrays (n, 2))."""
    e = b - a
    den = np.maximum(np.einsum("ij,ij->i", e, e), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", p - a, e) / den, 0.0, 1.0)
    result: FloatArray = a + t[:, None] * e
    return result


def _cross(o: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    result: FloatArray = (a[:, 0] - o[:, 0]) * (b[:, 1] - o[:, 1]) - (a[:, 1] - o[:, 1]) * (b[:, 0] - o[:, 0])
    return result


def _free_join(solids: Solids, u: FloatArray, v: FloatArray) -> bool:
    """The segment joining two closest points runs through free space: its inside (all but a
    JOIN_END share at each end, where it meets its own two edges) meets no surface, and its
    midpoint is outside every solid. A join along a side (two parallel sides' closest points
    tie, and the pair picked may lie on a third side) meets that side: not free."""
    e = v - u
    if solids.segment_clearance(u + JOIN_END * e, v - JOIN_END * e) <= TOUCH_M * JOIN_END:
        return False
    mid = u + 0.5 * e
    return not solids.inside_solid(float(mid[0]), float(mid[1]))


def _block_pairs(a: FloatArray, b: FloatArray, rows: range, at_least_m: float
                 ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(distance, closest point on the first, on the second) of every pair (i, j > i) with i in
    ``rows`` that is neither touching, crossing nor narrower than ``at_least_m``."""
    n = len(a)
    i = np.repeat(np.arange(rows.start, rows.stop), [n - 1 - r for r in rows])
    j = np.concatenate([np.arange(r + 1, n) for r in rows]) if len(i) else np.zeros(0, dtype=np.int64)
    pa, pb, qa, qb = a[i], b[i], a[j], b[j]
    # Two segments that do not cross are closest at an endpoint of one of them.
    cands = ((pa, _closest_to_segment(pa, qa, qb)), (pb, _closest_to_segment(pb, qa, qb)),
             (_closest_to_segment(qa, pa, pb), qa), (_closest_to_segment(qb, pa, pb), qb))
    d = np.stack([np.hypot(*(u - v).T) for u, v in cands])
    dist = d.min(axis=0)
    # Parallel sides tie along their overlap: join them across its middle (the mean of the tied
    # candidates), not at one end, where the join may run along a third side (a fence's, a
    # dead-end corridor's) and the gap would be lost.
    tied = (d <= dist + TOUCH_M)[:, :, None]
    count = tied.sum(axis=0)
    u = np.sum(np.stack([c[0] for c in cands]) * tied, axis=0) / count
    v = np.sum(np.stack([c[1] for c in cands]) * tied, axis=0) / count
    crossing = ((_cross(pa, pb, qa) * _cross(pa, pb, qb) < 0.0)
                & (_cross(qa, qb, pa) * _cross(qa, qb, pb) < 0.0))
    keep = (dist > TOUCH_M) & (dist >= at_least_m) & ~crossing
    return dist[keep], u[keep], v[keep]


def narrowest_gap_m(world: World, at_least_m: float = 0.0) -> float:
    """The world's narrowest gap at least ``at_least_m`` wide, in metres (``inf`` if none).

    With the rover's width as ``at_least_m`` it is the narrowest gap the rover can pass: a
    narrower one (a wedge where two obstacles nearly touch, a comb's teeth) it never enters,
    so it never has to come closer to anything there. Pairs of edges are taken PAIRS_PER_BLOCK
    or so at a time, so a world of many circles needs no more memory than a few blocks."""
    rings, boundary = _rings(world)
    # the solids as drawn here (a circle as its polygon): a join between two sides of one circle's
    # polygon runs between polygon and circle, outside the circle but inside what is measured
    solids = Solids(rings, (), boundary)
    a, b = solids.seg_a, solids.seg_b
    n = len(a)
    best = math.inf
    start = 0
    while start < n - 1:
        stop = start + 1
        pairs = n - 1 - start
        while stop < n - 1 and pairs + n - 1 - stop <= PAIRS_PER_BLOCK:
            pairs += n - 1 - stop
            stop += 1
        dist, u, v = _block_pairs(a, b, range(start, stop), at_least_m)
        for m in np.argsort(dist):
            if dist[m] >= best:
                break
            if _free_join(solids, u[m], v[m]):
                best = float(dist[m])
        start = stop
    return best
