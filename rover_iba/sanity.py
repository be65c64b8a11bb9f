"""What the service refuses to believe: poses that jump or hold still, ranges more optimistic
than what was just seen. Pure; the control loop (``Service.drive_to``) applies it between the
vehicle's state and the planner and says when it does.

* :class:`PoseCheck` flags a pose farther from the last one than the rover could have driven
  (an EKF or GPS glitch), and a position that has not changed at all while the rover was told to
  move (a frozen estimate, or a rover that is stuck). The loop stops, re-plans after a jump, and
  after a freeze stays stopped until the position changes.
* :class:`RangeGuard` keeps the obstacle points seen (twice running) in the last ``memory_s``
  (world frame, from the pose) and never lets a beam read much farther than a remembered point
  inside its cone, or read unknown where one is: against a sensor that reports free space where
  a wall is (a max-range return, a stuck reading, a dropout), it plans with the wall seen a
  moment ago. Only a big disagreement counts (1 m or a quarter of the reading), so noise is left
  alone. A single beam that suddenly reads much nearer than a tick ago while neither neighbour
  does is not believed until the next scan shows it again (a spurious return; a real obstacle
  is still there a tick later). Closing gaps narrower than the rover between near beams was
  tried too: it turned the h-shape world unreachable, so it is not done.

  The guard is off by default (``[safety] range_memory_s = 0``): switched on with 1.5 s, the
  rooms world ended "unreachable" where the planner alone reaches it (the cone test is more
  pessimistic than the sensor's own beam at corners), while in the false-free and stuck-sensor
  runs of tests/test_sensor_faults_e2e.py the planners did without it (no collision either way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rover_iba.types import Pose2D, RangeScan


@dataclass
class PoseCheck:
    max_speed_mps: float
    jump_margin_m: float = 0.5
    freeze_s: float = 1.5
    _last: Pose2D | None = None
    _last_t: float = 0.0
    _still_since: float | None = None
    _frozen_at: tuple[float, float] | None = None

    def reset(self) -> None:
        self._last, self._still_since, self._frozen_at = None, None, None

    def check(self, t_s: float, pose: Pose2D, commanded_mps: float) -> str | None:
        """``"jump"``, ``"frozen"`` (still frozen) or None for a pose taken at ``t_s``, with
        the forward speed last commanded."""
        last, last_t = self._last, self._last_t
        if last is None:
            self._last, self._last_t = pose, t_s
            return None
        moved = math.hypot(pose.x_m - last.x_m, pose.y_m - last.y_m)
        if moved > 0.0:   # the time a jump is judged by runs from the last change, not the last tick
            self._last, self._last_t = pose, t_s
        if moved > self.max_speed_mps * 1.5 * max(t_s - last_t, 0.0) + self.jump_margin_m:
            self._still_since, self._frozen_at = None, None
            return "jump"
        if self._frozen_at is not None:
            if (pose.x_m, pose.y_m) != self._frozen_at:
                self._frozen_at, self._still_since = None, None   # it moves again
                return None
            return "frozen"   # stays stopped: driving on a position known to be wrong is blind
        if moved == 0.0 and abs(commanded_mps) > 0.1:
            self._still_since = t_s if self._still_since is None else self._still_since
            if t_s - self._still_since >= self.freeze_s:
                self._frozen_at = (pose.x_m, pose.y_m)
                return "frozen"
        elif moved > 0.0:
            self._still_since = None
        return None


@dataclass
class RangeGuard:
    robot_radius_m: float
    memory_s: float = 1.5
    margin_m: float = 0.1
    _t: list[np.ndarray] = field(default_factory=list)
    _xy: list[np.ndarray] = field(default_factory=list)
    _prev: np.ndarray | None = None
    overridden: int = 0   # beam readings made more cautious, in all
    unconfirmed: int = 0  # sudden single-beam near returns held back for a tick, in all
    drop_m: float = 0.5

    def clear(self) -> None:
        self._t, self._xy, self._prev = [], [], None

    def _hold_unconfirmed(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Beams that dropped by more than ``drop_m`` since the last scan while both neighbours
        did not: take last scan's value for them this once (rings only). Also which beams read
        the same as a tick ago (within 0.3 m): only those may enter the memory."""
        prev, self._prev = self._prev, r.copy()
        n = len(r)
        if prev is None or len(prev) != n:
            return np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        with np.errstate(invalid="ignore"):
            steady = np.abs(r - prev) <= 0.3
        if n < 12:
            return np.zeros(n, dtype=bool), steady
        with np.errstate(invalid="ignore"):
            dropped = np.isfinite(r) & ~(prev - r <= self.drop_m)   # includes "was inf or NaN, now near"
        lone = dropped & ~np.roll(dropped, 1) & ~np.roll(dropped, -1)
        r[lone] = math.nan   # unknown, not last tick's "free", until the next scan confirms it
        return np.asarray(lone, dtype=bool), steady

    def filter(self, t_s: float, pose: Pose2D, scan: RangeScan) -> tuple[RangeScan, int]:
        """The scan to plan with, and how many beams it changed."""
        r = np.array(scan.range_m, dtype=float)
        b = np.asarray(scan.bearing_rad)
        fov = np.asarray(scan.fov_rad)
        held, steady = self._hold_unconfirmed(r)
        self.unconfirmed += int(held.sum())
        near = np.isfinite(r) & (r < np.asarray(scan.max_range_m)) & steady
        # the memory, before this scan joins it
        while self._t and t_s - float(self._t[0][0]) > self.memory_s:
            self._t.pop(0)
            self._xy.pop(0)
        changed = np.zeros(len(r), dtype=bool)
        if self._xy:
            pts = np.concatenate(self._xy)
            dx, dy = pts[:, 0] - pose.x_m, pts[:, 1] - pose.y_m
            dist = np.hypot(dx, dy)
            ang = np.arctan2(dy, dx) - pose.yaw_rad
            rel = np.abs((ang[None, :] - b[:, None] + np.pi) % (2 * np.pi) - np.pi)   # beams x points
            inside = rel <= (fov[:, None] / 2.0)
            remembered = np.where(inside, dist[None, :], np.inf).min(axis=1)
            # only a big disagreement counts (a wall that became "free"), never noise: the
            # memory holds the nearest of many noisy readings
            with np.errstate(invalid="ignore"):
                limit = np.where(np.isfinite(r), r - np.maximum(1.0, 0.25 * r), np.inf)
                worse = (remembered < limit) | (np.isnan(r) & np.isfinite(remembered))
            worse &= remembered >= 0.0
            r[worse] = remembered[worse]
            changed |= worse
        if near.any():
            a = pose.yaw_rad + b[near]
            xy = np.column_stack((pose.x_m + r[near] * np.cos(a), pose.y_m + r[near] * np.sin(a)))
            self._t.append(np.array([t_s]))
            self._xy.append(xy)
        n = int(changed.sum())
        self.overridden += n
        if not n and not held.any():
            return scan, 0
        return RangeScan.from_sequences(scan.bearing_rad, scan.fov_rad, r, scan.min_range_m, scan.max_range_m), n
