"""A bounded memory of what the sensors have seen, and the shortest way to the goal through it.

The IBA paper decides from the current scan alone (its own admitted limit): it forgets an
obstacle as soon as it turns away from it, so it can leave an edge toward a wall it saw a moment
ago, choose the long way round something larger than its sensor range, and circle an island it
has already been round. :class:`ObstacleMemory` keeps, in the world frame, an occupancy grid of
what has been sensed:

* a cell an obstacle point lands in gains ``HIT`` (up to ``CAP``); a cell a reading vouches is
  free (inside a beam's cone, short of its return, and not next to a cell this scan hit: a ray
  grazing a wall must not wear it away) loses ``MISS``; it counts as an obstacle from
  ``OCCUPIED`` on. A wall seen a few times takes many free readings to clear; a spurious return,
  seen free at the next scans, is gone at once;
* the grid covers a fixed square around the start and the goal and an obstacle not seen again for
  ``max_age_s`` is forgotten: size and age are bounded, so the cost of a step stays bounded.

Nothing is known before it is sensed: unknown cells are free. :meth:`ObstacleMemory.plan` finds
the shortest way from the goal to every cell through what is known (Dijkstra on the 8-connected
grid, scipy.sparse.csgraph), with cells nearer an obstacle than the body's radius plus the minimum
margin blocked and cells nearer than the preferred margin made dearer, so a route keeps the
follow margin round corners where the gap allows and squeezes only where it must. Its answer is
a :class:`Route` (the cost-to-goal field, from which the way on is read anywhere) or None when the
known obstacles separate the rover from the goal for the body. That is no proof: beam widths and
the points filled in between returns narrow doors. :meth:`ObstacleMemory.walled_off` is what an
``unreachable`` may rest on: a second score, ``walls``, counts only direct returns from close by,
and the question is whether they leave even a point a way through.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.ndimage import distance_transform_edt, label
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from rover_iba.types import FloatArray, Point2D

HIT = 3
HIT_WIDE = 1               # a point of a wide sector's arc: the return is somewhere on the arc, not here
MISS = 1
OCCUPIED = 3
CONFIRMED = 6              # hit at least twice more than seen free: what an unreachable proof rests on
CAP = 30                   # a wall seen from many scans outlasts as many grazing rays
CELL_M = 0.2
PLAN_MARGIN_M = 2.0        # around everything that matters, for the planning window
UNREACHED = 1e8
KEEP_FROM_M = 0.3          # a shortcut keeps the way's margin from this far on (see Route.waypoint)
NEAR_START_M = 0.5         # a rover inside a margin starts its way from the nearest open cell this close
_NEIGHBOURS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0)))


@dataclass(frozen=True)
class Window:
    """The part of the grid a plan covers: rows i0..i1, columns j0..j1 (exclusive ends)."""

    i0: int
    i1: int
    j0: int
    j1: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.i1 - self.i0, self.j1 - self.j0


class Route:
    """The cost-to-goal field of one plan; read the way on from anywhere inside its window."""

    def __init__(self, memory: ObstacleMemory, window: Window, cost: FloatArray, blocked: npt.NDArray[np.bool_],
                 version: int, gap: FloatArray, keep_m: float) -> None:
        self.memory, self.window, self.cost, self.blocked, self.version = memory, window, cost, blocked, version
        # each cell's distance to the nearest obstacle cell, and the gap a shortcut keeps where
        # the way itself does (the preferred margin; see waypoint)
        self.gap, self.keep_m = gap, keep_m
        self._down: npt.NDArray[np.int64] | None = None

    def cost_at(self, p: Point2D) -> float:
        ij = self.memory.cell(p)
        w = self.window
        if ij is None or not (w.i0 <= ij[0] < w.i1 and w.j0 <= ij[1] < w.j1):
            return math.inf
        c = float(self.cost[ij[0] - w.i0, ij[1] - w.j0])
        return math.inf if c >= UNREACHED else c

    def path(self, start: Point2D, max_cells: int = 60) -> list[Point2D]:
        """The steepest way down the field from ``start`` (world points, at most ``max_cells``)."""
        w, mem = self.window, self.memory
        ij = mem.cell(start)
        if ij is None:
            return []
        i, j = ij[0] - w.i0, ij[1] - w.j0
        h, wd = self.cost.shape
        if not (0 <= i < h and 0 <= j < wd):
            return []
        if self.cost[i, j] >= UNREACHED:   # inside an inflated obstacle: start at the nearest reached cell
            k = math.ceil(NEAR_START_M / mem.cell_m)
            sub = self.cost[max(0, i - k):i + k + 1, max(0, j - k):j + k + 1]
            reached = np.argwhere(sub < UNREACHED)
            if not len(reached):
                return []
            off = reached + np.array([max(0, i - k), max(0, j - k)]) - np.array([i, j])
            a, b = reached[int(np.argmin(np.hypot(off[:, 0], off[:, 1])))]
            i, j = int(a) + max(0, i - k), int(b) + max(0, j - k)
        out = [mem.centre(i + w.i0, j + w.j0)]
        for _ in range(max_cells):
            if self.cost[i, j] <= 0.0:
                break
            k = int(self._downhill()[i, j])
            if k < 0:
                break
            i, j = divmod(k, wd)
            out.append(mem.centre(i + w.i0, j + w.j0))
        return out

    def _downhill(self) -> npt.NDArray[np.int64]:
        """Each cell's next cell down the field (flat index in the window; -1 where none is
        lower): of the eight neighbours the lowest, the first in row-major order on a tie,
        computed once a route (what a walk down it cell by cell asked, at every step)."""
        if self._down is None:
            h, wd = self.cost.shape
            padded = np.pad(self.cost, 1, constant_values=np.inf)
            best = self.cost.copy()
            down = np.full((h, wd), -1, dtype=np.int64)
            flat = np.arange(h * wd, dtype=np.int64).reshape(h, wd)
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    if di or dj:
                        there = padded[1 + di:1 + di + h, 1 + dj:1 + dj + wd]
                        lower = there < best
                        best = np.where(lower, there, best)
                        down = np.where(lower, flat + (di * wd + dj), down)
            self._down = down
        return self._down

    def waypoint(self, start: Point2D, lookahead_m: float) -> Point2D | None:
        """The farthest point of the way on, within ``lookahead_m`` along it, that the rover can
        see straight from ``start`` through unblocked cells, on a line that comes no closer to
        an obstacle than the way does up to there (or than ``keep_m``, whichever is less): the
        way bends round a corner at the preferred margin, and a shortcut across that bend may
        not shave the corner to the minimum one (rooms, lidar72: 0.08 m from a door jamb)."""
        path = self.path(start, max_cells=int(lookahead_m / CELL_M * 1.5) + 2)
        if len(path) < 2:
            return None
        ends = [path[1]]
        travelled = 0.0
        for p, q in itertools.pairwise(path):
            travelled += p.distance_to(q)
            if travelled > lookahead_m:
                break
            ends.append(q)
        # the way's own closest approach up to each end, capped at keep_m, less half a cell's
        # diagonal (the way runs through cell centres, a line anywhere in its cells)
        i, j, _ = self._window_cells(np.array([q.x_m for q in ends]), np.array([q.y_m for q in ends]))
        along = np.minimum.accumulate(self.gap[i, j])[1:]   # the way's cells lie in its window
        keep = np.minimum(along, self.keep_m) - self.memory.cell_m * math.sqrt(0.5)
        clear = self.clear_lines(start, ends[1:], keep)
        return ends[1 + int(np.flatnonzero(clear)[-1])] if clear.any() else path[1]

    def _window_cells(self, xs: FloatArray, ys: FloatArray
                      ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
        """The window's (row, column) of each world point, and whether it lies in the window."""
        i, j = self.memory.cells(xs, ys)
        w = self.window
        i, j = i - w.i0, j - w.j0
        return i, j, (i >= 0) & (i < w.shape[0]) & (j >= 0) & (j < w.shape[1])

    def clear_lines(self, a: Point2D, ends: list[Point2D], keep_m: FloatArray | None = None) -> npt.NDArray[np.bool_]:
        """Per end, no blocked cell on the straight segment from ``a`` to it (and, given
        ``keep_m``, no cell nearer an obstacle than that end's ``keep_m`` beyond the first
        KEEP_FROM_M, where a rover inside the margin is still leaving it), sampled every half
        cell, all in one pass: the samples are numpy's linspace's own (i * step + start, the end
        exactly)."""
        if not ends:
            return np.zeros(0, dtype=bool)
        bx = np.array([q.x_m for q in ends])
        by = np.array([q.y_m for q in ends])
        n = np.array([max(2, int(a.distance_to(q) / (CELL_M * 0.5)) + 1) for q in ends], dtype=np.int64)
        first = np.cumsum(n) - n
        step = (np.arange(int(n.sum())) - np.repeat(first, n)).astype(np.float64)
        xs = step * np.repeat((bx - a.x_m) / (n - 1), n).astype(np.float64) + a.x_m
        ys = step * np.repeat((by - a.y_m) / (n - 1), n).astype(np.float64) + a.y_m
        last = first + n - 1
        xs[last], ys[last] = bx, by
        i, j, inside = self._window_cells(xs, ys)
        hit = np.zeros(len(xs), dtype=bool)
        hit[inside] = self.blocked[i[inside], j[inside]]
        if keep_m is not None:
            near = np.zeros(len(xs), dtype=bool)
            near[inside] = self.gap[i[inside], j[inside]] < np.repeat(keep_m, n)[inside]
            hit |= near & (np.hypot(xs - a.x_m, ys - a.y_m) >= KEEP_FROM_M)
        return ~np.logical_or.reduceat(hit, first)


def unique_ints(a: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """``np.unique`` of a small integer array by sorting: numpy 2.4's hash-based unique took ten
    times as long on the few thousand cells of one scan (measured: 793 against 75 us)."""
    if len(a) < 2:
        return a
    s = np.sort(a)
    return s[np.concatenate(([True], s[1:] != s[:-1]))]


def pinched(occ: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """Free cells whose obstacle neighbours (of the eight) form more than one run round them:
    the cell joins two obstacle cells that are not otherwise touching, a gap one cell wide."""
    padded = np.pad(occ, 1, constant_values=False)
    n, m = occ.shape
    ring = [padded[1 + di:1 + di + n, 1 + dj:1 + dj + m]
            for di, dj in ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))]
    starts = np.zeros(occ.shape, dtype=np.int8)
    for k in range(8):
        starts += ring[k] & ~ring[k - 1]
    return ~occ & (starts >= 2)


class ObstacleMemory:
    def __init__(self, start: Point2D, goal: Point2D, margin_m: float = 30.0, max_side_m: float = 200.0,
                 max_age_s: float = 900.0, cell_m: float = CELL_M) -> None:
        self.cell_m = cell_m
        side = min(max_side_m, max(abs(goal.x_m - start.x_m), abs(goal.y_m - start.y_m)) + 2 * margin_m)
        self.n = math.ceil(side / cell_m)
        cx, cy = (start.x_m + goal.x_m) / 2, (start.y_m + goal.y_m) / 2
        self.x0, self.y0 = cx - self.n * cell_m / 2, cy - self.n * cell_m / 2
        self.score = np.zeros((self.n, self.n), dtype=np.int8)
        self.walls = np.zeros((self.n, self.n), dtype=np.int8)   # the same, from direct returns only
        self.seen_t = np.full((self.n, self.n), -np.inf, dtype=np.float32)
        self.max_age_s = max_age_s
        self.version = 0          # counts cells that became obstacles
        self._fresh: list[tuple[int, int]] = []   # cells that became obstacles since the last plan
        self._graph: tuple[Window, npt.NDArray[np.int64], npt.NDArray[np.int64], FloatArray] | None = None
        self.plans = 0
        self._ring = np.array([di * self.n + dj for di in (-1, 0, 1) for dj in (-1, 0, 1)], dtype=np.int64)
        self._near = np.zeros(self.n * self.n, dtype=bool)   # scratch for sense(), all False between calls

    # --- cells ----------------------------------------------------------------------------------

    def cells(self, x: FloatArray, y: FloatArray) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        return (np.floor((np.asarray(x) - self.x0) / self.cell_m).astype(np.int64),
                np.floor((np.asarray(y) - self.y0) / self.cell_m).astype(np.int64))

    def _flat(self, x: FloatArray, y: FloatArray) -> npt.NDArray[np.int64]:
        """The flat index (i * n + j) of each point's cell, -1 for a point outside the square."""
        i, j = self.cells(x, y)
        return np.where((i >= 0) & (i < self.n) & (j >= 0) & (j < self.n), i * self.n + j, -1)

    def cell(self, p: Point2D) -> tuple[int, int] | None:
        i = math.floor((p.x_m - self.x0) / self.cell_m)
        j = math.floor((p.y_m - self.y0) / self.cell_m)
        return (i, j) if 0 <= i < self.n and 0 <= j < self.n else None

    def centre(self, i: int, j: int) -> Point2D:
        return Point2D(self.x0 + (i + 0.5) * self.cell_m, self.y0 + (j + 0.5) * self.cell_m)

    def occupied(self, t_s: float, at_least: int = OCCUPIED) -> npt.NDArray[np.bool_]:
        return (self.score >= at_least) & (t_s - self.seen_t <= self.max_age_s)

    def line_clear(self, a: Point2D, b: Point2D, clearance_m: float, t_s: float | None = None) -> bool:
        """Driving from a to b does not bring the body within ``clearance_m`` of a known obstacle
        cell (its centre; half a cell is allowed for where in the cell the surface is) that it is
        not already that close to: a rover squeezing past a corner may still move away from it."""
        lo_x, hi_x = min(a.x_m, b.x_m) - clearance_m, max(a.x_m, b.x_m) + clearance_m
        lo_y, hi_y = min(a.y_m, b.y_m) - clearance_m, max(a.y_m, b.y_m) + clearance_m
        lo_i, lo_j = self.cells(np.array([lo_x]), np.array([lo_y]))
        hi_i, hi_j = self.cells(np.array([hi_x]), np.array([hi_y]))
        i0, j0 = max(0, int(lo_i[0])), max(0, int(lo_j[0]))
        i1, j1 = min(self.n, int(hi_i[0]) + 1), min(self.n, int(hi_j[0]) + 1)
        if i0 >= i1 or j0 >= j1:
            return True
        sub = self.score[i0:i1, j0:j1] >= OCCUPIED
        if t_s is not None:
            sub &= (t_s - self.seen_t[i0:i1, j0:j1]) <= self.max_age_s
        oi, oj = np.nonzero(sub)
        if not len(oi):
            return True
        px = self.x0 + (oi + i0 + 0.5) * self.cell_m
        py = self.y0 + (oj + j0 + 0.5) * self.cell_m
        dx, dy = b.x_m - a.x_m, b.y_m - a.y_m
        seg2 = dx * dx + dy * dy
        u = np.clip(((px - a.x_m) * dx + (py - a.y_m) * dy) / seg2, 0.0, 1.0) if seg2 > 0 else np.zeros(len(px))
        d = np.hypot(px - (a.x_m + u * dx), py - (a.y_m + u * dy))
        d_start = np.hypot(px - a.x_m, py - a.y_m)
        return not bool(((d < clearance_m - self.cell_m / 2) & (d < d_start - 0.05)).any())

    # --- sensing --------------------------------------------------------------------------------

    def sense(self, t_s: float, hits_x: FloatArray, hits_y: FloatArray, free_x: FloatArray,
              free_y: FloatArray, gain: int = HIT, direct: int = 0) -> None:
        """Obstacle points seen now, and points a reading vouches are free now (world frame).
        The first ``direct`` hits are returns themselves (not points filled in between them):
        they alone also score ``walls``, what :meth:`walled_off` rests on.

        A free point next to a cell hit in this same scan does not clear anything: a ray that
        grazes a wall on its way to a farther part of it passes within a cell of the wall's
        surface, and would otherwise wear away the wall it runs along."""
        score, walls, seen = self.score.reshape(-1), self.walls.reshape(-1), self.seen_t.reshape(-1)  # views
        hit_flat = self._flat(hits_x, hits_y)
        hit_cells = unique_ints(hit_flat[hit_flat >= 0])
        # duplicates are harmless below (each write of a cell writes the same value): no sort
        free_cells = self._flat(free_x, free_y)
        free_cells = free_cells[free_cells >= 0]
        if len(hit_cells) and len(free_cells):
            near = (hit_cells[:, None] + self._ring[None, :]).ravel()
            near = near[(near >= 0) & (near < self._near.size)]
            self._near[near] = True
            free_cells = free_cells[~self._near[free_cells]]
            self._near[near] = False
        if len(free_cells):
            score[free_cells] = np.maximum(0, score[free_cells] - MISS).astype(np.int8)
            walls[free_cells] = np.maximum(0, walls[free_cells] - MISS).astype(np.int8)
        if direct:
            cells = unique_ints(hit_flat[:direct][hit_flat[:direct] >= 0])
            walls[cells] = np.minimum(CAP, walls[cells] + gain).astype(np.int8)
        if not len(hit_cells):
            return
        # occupied(), at these cells only (the whole grid each step cost more than the rest of sense())
        before = (score[hit_cells] >= OCCUPIED) & (t_s - seen[hit_cells] <= self.max_age_s)
        score[hit_cells] = np.minimum(CAP, score[hit_cells] + gain).astype(np.int8)
        seen[hit_cells] = t_s
        new = ~before & (score[hit_cells] >= OCCUPIED)
        if new.any():
            self.version += int(new.sum())
            fresh = hit_cells[new]
            self._fresh.extend(zip((fresh // self.n).tolist(), (fresh % self.n).tolist(), strict=True))

    def block(self, points: list[Point2D], t_s: float, spread: int = 0) -> None:
        """Mark these places (and ``spread`` cells round each) as obstacles for good: the rover
        tried and could not pass."""
        for q in points:
            c = self.cell(q)
            if c is None:
                continue
            sl = (slice(max(0, c[0] - spread), c[0] + spread + 1), slice(max(0, c[1] - spread), c[1] + spread + 1))
            self.score[sl] = CAP
            self.seen_t[sl] = np.float32(t_s + 1e9)
        self.version += len(points)

    # --- planning -------------------------------------------------------------------------------

    def fresh_near(self, points: list[Point2D], within_m: float) -> bool:
        """Has a cell become an obstacle, since the last plan, within ``within_m`` of these points?"""
        if not self._fresh or not points:
            return False
        f = np.array(self._fresh, dtype=np.float64)
        fx, fy = self.x0 + (f[:, 0] + 0.5) * self.cell_m, self.y0 + (f[:, 1] + 0.5) * self.cell_m
        p = np.array([(q.x_m, q.y_m) for q in points])
        d = np.hypot(fx[None, :] - p[:, 0:1], fy[None, :] - p[:, 1:2])
        return bool((d < within_m).any())

    def _window(self, t_s: float, points: list[Point2D]) -> Window | None:
        """Everything that matters (the points and every known obstacle) plus PLAN_MARGIN_M: a
        shortest way never needs to leave it, since outside it all is free."""
        idx = [self.cell(p) for p in points]
        if any(c is None for c in idx):
            return None
        ii = [c[0] for c in idx if c is not None]
        jj = [c[1] for c in idx if c is not None]
        occ = np.nonzero(self.occupied(t_s))
        if len(occ[0]):
            ii += [int(occ[0].min()), int(occ[0].max())]
            jj += [int(occ[1].min()), int(occ[1].max())]
        pad = math.ceil(PLAN_MARGIN_M / self.cell_m)
        # whole tens of cells, so consecutive plans often reuse the same graph layout
        i0 = max(0, (min(ii) - pad) // 10 * 10)
        i1 = min(self.n, -(-(max(ii) + pad + 1) // 10) * 10)
        j0 = max(0, (min(jj) - pad) // 10 * 10)
        j1 = min(self.n, -(-(max(jj) + pad + 1) // 10) * 10)
        return Window(i0, i1, j0, j1)

    def _edges(self, w: Window) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], FloatArray]:
        if self._graph is not None and self._graph[0] == w:
            return self._graph[1], self._graph[2], self._graph[3]
        h, wd = w.shape
        idx = np.arange(h * wd).reshape(h, wd)
        a_list, b_list, length = [], [], []
        for di, dj, step in _NEIGHBOURS:
            j_lo, j_hi = (0, wd - dj) if dj >= 0 else (-dj, wd)
            a = idx[0:h - di, j_lo:j_hi].ravel()
            b = idx[di:h, j_lo + dj:j_hi + dj].ravel()
            a_list.append(a)
            b_list.append(b)
            length.append(np.full(len(a), step))
        a_all, b_all, l_all = np.concatenate(a_list), np.concatenate(b_list), np.concatenate(length)
        self._graph = (w, a_all, b_all, l_all)
        return a_all, b_all, l_all

    def plan(self, t_s: float, goal: Point2D, here: Point2D, radius_m: float, min_margin_m: float,
             follow_margin_m: float, at_least: int = OCCUPIED) -> Route | None:
        """The cost-to-goal field through what is known; None when the known obstacles part the
        rover from the goal (or either lies outside the memory's square). ``at_least``: the score
        a cell needs to count."""
        self._fresh = []
        w = self._window(t_s, [goal, here])
        if w is None:
            return None
        self.plans += 1
        occ = self.occupied(t_s, at_least)[w.i0:w.i1, w.j0:w.j1]
        dist = (distance_transform_edt(~occ) * self.cell_m) if occ.any() else np.full(w.shape, math.inf)
        # an obstacle cell's centre may lie up to half a cell's diagonal behind the surface it
        # stands for: a cell is blocked only when the body surely would not fit (a 1 m door stays
        # open, and so does the cell of a rover squeezing past a corner at the minimum margin)
        hard = radius_m + min_margin_m - self.cell_m * math.sqrt(0.5)
        soft = radius_m + follow_margin_m
        blocked = dist < hard
        if hard <= self.cell_m:
            # a margin this small leaves every free cell open, even one pinched between two
            # obstacle cells: a wall with one cell missing (its corner, or a cell a grazing ray
            # wore away) would leak. A pinched cell stays shut; a gap two cells wide stays open.
            blocked |= pinched(occ)
        gc = self.cell(goal)
        assert gc is not None
        gi, gj = gc[0] - w.i0, gc[1] - w.j0
        blocked[gi, gj] = False   # a goal inside a margin is still where the rover is sent
        hc = self.cell(here)
        assert hc is not None
        blocked &= ~self._start_pocket(occ, blocked, (hc[0] - w.i0, hc[1] - w.j0))
        # dearer near obstacles: up to 3x at the hard limit, falling to 1x at the preferred margin
        penalty = np.where(dist < soft, 1.0 + 2.0 * (soft - dist) / max(soft - hard, 1e-6), 1.0)
        a, b, length = self._edges(w)
        flat_blocked, flat_pen = blocked.ravel(), penalty.ravel()
        ok = ~(flat_blocked[a] | flat_blocked[b])
        weight = 0.5 * (flat_pen[a[ok]] + flat_pen[b[ok]]) * length[ok] * self.cell_m
        n = w.shape[0] * w.shape[1]
        graph = csr_matrix((weight, (a[ok], b[ok])), shape=(n, n))
        cost = dijkstra(graph, directed=False, indices=gi * w.shape[1] + gj)
        field = np.where(np.isfinite(cost), cost, UNREACHED).reshape(w.shape)
        route = Route(self, w, field, blocked, self.version, dist, soft)
        return None if route.cost_at(here) == math.inf else route

    def walled_off(self, t_s: float, goal: Point2D, here: Point2D) -> bool:
        """The returns seen more than once (``walls`` ≥ CONFIRMED: direct returns only, not the
        points filled in between neighbouring ones nor what :meth:`block` marked) leave no chain
        of side-by-side free cells from the rover to the goal: not even a point could pass.
        What an unreachable proof may rest on: a door seen from afar, its jambs' cells reaching
        half a metre into it, stays open while one free cell crosses it, and a wall with a hole
        a cell wide is no proof. False when either point lies outside the square."""
        w = self._window(t_s, [goal, here])
        if w is None:
            return False
        sl = (slice(w.i0, w.i1), slice(w.j0, w.j1))
        seen = self.seen_t[sl]
        # block() stamps its cells 1e9 s ahead; float32 may round a fresh stamp a little past t_s
        occ = (self.walls[sl] >= CONFIRMED) & (t_s - seen <= self.max_age_s) & (seen < t_s + 1e8)
        # one free cell all round: beyond the window (or the grid's edge) nothing is known, so
        # everything out there is one open space, never a wall
        occ = np.pad(occ, 1, constant_values=False)
        gc, hc = self.cell(goal), self.cell(here)
        assert gc is not None and hc is not None
        gi, gj, hi, hj = gc[0] - w.i0 + 1, gc[1] - w.j0 + 1, hc[0] - w.i0 + 1, hc[1] - w.j0 + 1
        occ[gi, gj] = occ[hi, hj] = False
        labels, _ = label(~occ)   # 4-connected: a staircase of wall cells is watertight
        return bool(labels[gi, gj] != labels[hi, hj])

    def _start_pocket(self, occ: npt.NDArray[np.bool_], blocked: npt.NDArray[np.bool_],
                      here: tuple[int, int]) -> npt.NDArray[np.bool_]:
        """Where the rover may go to leave the margin it stands in (squeezing past a wall, or
        quantisation): the blocked cells joined to its own through blocked free cells, never
        across an obstacle or a pinched gap, within ``NEAR_START_M``. Its way starts from the
        nearest open cell beyond them, on its own side of every wall."""
        out = np.zeros(occ.shape, dtype=bool)
        i, j = here
        k = math.ceil(NEAR_START_M / self.cell_m)
        i0, j0 = max(0, i - k), max(0, j - k)
        box = (slice(i0, i + k + 1), slice(j0, j + k + 1))
        inside = blocked[box] & ~occ[box] & ~pinched(occ[box])
        inside[i - i0, j - j0] = True      # where the rover is, it is
        labels, _ = label(inside)
        out[box] = labels == labels[i - i0, j - j0]
        return out
