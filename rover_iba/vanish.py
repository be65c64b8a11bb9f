"""Telling "nothing there" from "no data": a reading that jumps from an obstacle to nothing.

ArduPilot re-streams its proximity sectors as DISTANCE_SENSOR, and a sector that has had no
data for a second (a blocked or failed part of the lidar, or no valid slot in the last
OBSTACLE_DISTANCE) goes out at ``max_distance``: exactly what "nothing within range" looks like
(AP_Proximity_Boundary_3D.cpp; docs/reliability.md). A static obstacle cannot leave a sector
without the rover moving: when a reading that was an obstacle becomes "nothing in range" while
the obstacle's last known place (its arc, for a wide sector) still covers half of the beam's
cone, :class:`VanishGuard` keeps reporting it there, at its distance from where the rover is
now. Once the rover's own motion has left the remembered arc covering less than half of the
cone (it turned away, drove past: the obstacle may have left with that half; driving at it
only widens the arc, which still covers the cone), or the beam reads an obstacle again, the
memory goes. Gradual change (an
obstacle seen receding) is never held: only a jump to "nothing". Only wide beams (a sector of
more than WIDE_RAD) are held: a narrow beam that sweeps past an obstacle's edge jumps to "nothing"
all the time (a lidar slot passing a door jamb), and a lidar says "no data" in its own message
(OBSTACLE_DISTANCE's UINT16_MAX, already unknown). Pure; world frame from the pose.
"""

from __future__ import annotations

import math

import numpy as np

from rover_iba.types import FloatArray, Pose2D, RangeScan

ARC_POINTS = 7          # at least this many points across a beam's field of view to remember an obstacle by
ARC_SPACING_M = 0.1     # and no farther apart than this along the arc (a far return's arc is long)
ARC_POINTS_MAX = 129
HOLD_FRACTION = 0.5     # held while the remembered arc still covers at least this much of the cone
WIDE_RAD = math.radians(10.0)


Beam = tuple[float, float]   # (bearing, field of view), rounded: a beam's identity whatever the layout


def _beam_keys(scan: RangeScan) -> list[Beam]:
    return [(round(float(b), 4), round(float(f), 4)) for b, f in zip(scan.bearing_rad, scan.fov_rad, strict=True)]


class VanishGuard:
    """Keyed by each beam's bearing and width, not its index, so a source joining the picture
    (the scan's layout changes) keeps what is held; the arc is placed from the pose the obstacle
    was last seen from and from the pose where that same reading first came (ArduPilot repeats a
    stale one), each judged alone for coverage."""

    def __init__(self) -> None:
        self._last: dict[Beam, tuple[float, Pose2D]] = {}   # beam -> its last raw range and the pose then
        self._held: dict[Beam, FloatArray] = {}             # beam -> remembered arcs (arcs x points x 2)
        self._first: dict[Beam, Pose2D] = {}                 # beam -> where its last reading first came
        self.held_readings = 0                               # beam readings held, in all
        self._layout: tuple[FloatArray, FloatArray, list[Beam]] | None = None   # the last scan's keys

    def _keys(self, scan: RangeScan) -> list[Beam]:
        bearing, fov = np.asarray(scan.bearing_rad), np.asarray(scan.fov_rad)
        if self._layout is not None and np.array_equal(self._layout[0], bearing) \
                and np.array_equal(self._layout[1], fov):
            return self._layout[2]        # the same layout as last time (almost always)
        keys = _beam_keys(scan)
        self._layout = (bearing.copy(), fov.copy(), keys)
        return keys

    def clear(self) -> None:
        """Forget everything (the pose itself jumped: old world points mean nothing)."""
        self._last.clear()
        self._first.clear()
        self._held.clear()

    def filter(self, pose: Pose2D, scan: RangeScan) -> tuple[RangeScan, int]:
        """The scan to plan with, and how many beams it held."""
        r = np.array(scan.range_m, dtype=float)
        keys = self._keys(scan)
        bearing = np.asarray(scan.bearing_rad)
        fov = np.asarray(scan.fov_rad)
        max_range = np.asarray(scan.max_range_m)
        held = 0
        for i, (key, raw) in enumerate(zip(keys, r.tolist(), strict=True)):
            before, first = self._last.get(key), self._first.get(key)
            self._last[key] = (raw, pose)   # raw: a held beam reads inf, so it is not re-anchored
            if before is None or raw != before[0]:
                self._first[key] = pose     # where this reading first came (ArduPilot repeats a stale one)
            if raw != math.inf:
                self._held.pop(key, None)          # a reading again (an obstacle, or unknown): it speaks for itself
                continue
            if key not in self._held:
                if before is None or not math.isfinite(before[0]) or fov[i] <= WIDE_RAD:
                    continue
                seen_r, seen_from = before        # placed from where it was seen, not from here
                # ... and from where that same reading first came: a sector ArduPilot stopped
                # getting data for repeats its last distance for 1.3-1.9 s before max_distance,
                # and placed only from the last pose the block was held 0.6 m beyond its face
                # (a helper's review); both arcs are kept, so the nearer one speaks
                n = min(ARC_POINTS_MAX, max(ARC_POINTS, math.ceil(seen_r * fov[i] / ARC_SPACING_M) + 1))
                arcs = []
                for origin in dict.fromkeys((first or seen_from, seen_from)):
                    a = origin.yaw_rad + bearing[i] + np.linspace(-fov[i] / 2, fov[i] / 2, n)
                    arcs.append(np.column_stack((origin.x_m + seen_r * np.cos(a), origin.y_m + seen_r * np.sin(a))))
                self._held[key] = np.stack(arcs)      # arcs x points x 2
            arcs_held = self._held[key]
            pts = arcs_held.reshape(-1, 2)
            dx, dy = pts[:, 0] - pose.x_m, pts[:, 1] - pose.y_m
            dist = np.hypot(dx, dy)
            rel = np.remainder(np.arctan2(dy, dx) - pose.yaw_rad - bearing[i] + math.pi, math.tau) - math.pi
            half = fov[i] / 2
            # How much of the cone the remembered arc still covers. Turning away or driving past
            # moves the arc out sideways; driving at it only widens it beyond the cone (counting
            # arc points instead dropped a block the rover was driving straight at, 40 % of the
            # way there: a genuine-SITL test touched it).
            # Each arc's points are in arc order: unwrapped, their angles are one interval even
            # where the arc passes behind the rover (it stopped inside the arc's chord and turned
            # round). With two arcs, each is judged alone and the one that covers more counts
            # (unwrapped together, two nearly equal arcs each wider than half a turn from inside
            # their chord covered the whole cone at any heading: a helper's review).
            u = np.unwrap(rel.reshape(arcs_held.shape[:2]), axis=1)
            covered = max(min(float(fov[i]), sum(max(0.0, min(hi, half + k) - max(lo, -half + k))
                                                 for k in (-math.tau, 0.0, math.tau)))
                          for lo, hi in zip(u.min(axis=1).tolist(), u.max(axis=1).tolist(), strict=True))
            near = dist <= max_range[i]
            if covered < HOLD_FRACTION * fov[i] or not np.any(near):
                del self._held[key]       # the rover's motion explains the change: believe it
                continue
            inside = near & (np.abs(rel) <= half + 1e-9)
            r[i] = float(dist[inside].min() if np.any(inside) else dist[near].min())
            held += 1
        self.held_readings += held
        if not held:
            return scan, 0
        return RangeScan.from_sequences(scan.bearing_rad, scan.fov_rad, r, scan.min_range_m, scan.max_range_m), held
