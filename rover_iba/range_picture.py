"""One range picture from whatever range messages the vehicle sends, with the age of each reading.

Sources (shared/reference/ardupilot-rover-mavlink.md):

* DISTANCE_SENSOR: a rangefinder (id = instance, its orientation) or one of ArduPilot's 8
  proximity sectors (ids 10-17, orientation = sector). Each (component, id) is one beam.
* OBSTACLE_DISTANCE: up to 72 slots from a lidar (bridge), body or north frame.

While an OBSTACLE_DISTANCE is fresh the picture is the lidar's slots plus every rangefinder;
ArduPilot's proximity sectors are left out then, since they are derived from the same lidar.
Without a fresh lidar it is every DISTANCE_SENSOR beam. Each source keeps its place once seen,
so the scan has a stable layout; a reading older than ``max_age_s`` is NaN (unknown), and the
snapshot says how old its oldest source is, so the service can stop on any stale one. What
cannot be used is dropped and counted by reason, never passed on.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace

from rover_iba.mavlink.codec import (
    BeamReading,
    beam_from_distance_sensor,
    beams_from_obstacle_distance,
    scan_from_beams,
)
from rover_iba.mavlink.dialect import PROXIMITY_ID_FIRST, PROXIMITY_SECTORS, MAVMessage
from rover_iba.types import RangeScan


@dataclass(frozen=True)
class RangeSnapshot:
    scan: RangeScan
    newest_t_s: float   # arrival time of the newest reading in the scan
    oldest_t_s: float   # arrival time of the oldest reading in the scan
    source: str         # "obstacle_distance" or "distance_sensor"


class RangePicture:
    def __init__(self, max_age_s: float = 0.5) -> None:
        self.max_age_s = max_age_s
        self._beams: dict[tuple[int, int], tuple[BeamReading, float]] = {}
        self._lidar: tuple[list[BeamReading], float] | None = None
        self.accepted = 0
        self.dropped: Counter[str] = Counter()

    def add_distance_sensor(self, msg: MAVMessage, t_s: float) -> bool:
        beam, why = beam_from_distance_sensor(msg)
        if beam is None:
            if why != "not horizontal":
                self.dropped[f"distance_sensor: {why}"] += 1
            return False
        self._beams[(msg.get_srcComponent(), int(msg.id))] = (beam, t_s)
        self.accepted += 1
        return True

    def add_obstacle_distance(self, msg: MAVMessage, yaw_rad: float, t_s: float) -> bool:
        beams, invalid, why = beams_from_obstacle_distance(msg, yaw_rad)
        if invalid:
            self.dropped["obstacle_distance: slot out of limits"] += invalid
        if not beams:
            self.dropped[f"obstacle_distance: {why or 'no valid slot'}"] += 1
            return False
        self._lidar = (beams, t_s)
        self.accepted += 1
        return True

    def snapshot(self, now_s: float) -> RangeSnapshot | None:
        """The current picture, or None when no reading at all is young enough."""
        lidar_fresh = self._lidar is not None and now_s - self._lidar[1] <= self.max_age_s
        sources: list[tuple[BeamReading, float]] = []
        if lidar_fresh and self._lidar is not None:
            beams, t = self._lidar
            sources += [(b, t) for b in beams]
        for (_, sensor_id), (beam, t) in sorted(self._beams.items()):
            if lidar_fresh and PROXIMITY_ID_FIRST <= sensor_id < PROXIMITY_ID_FIRST + PROXIMITY_SECTORS:
                continue
            sources.append((beam, t))
        times = [t for _, t in sources]
        if not sources or now_s - max(times) > self.max_age_s:
            return None
        beams = [b if now_s - t <= self.max_age_s else replace(b, range_m=math.nan) for b, t in sources]
        return RangeSnapshot(scan_from_beams(beams), max(times), min(times),
                             "obstacle_distance" if lidar_fresh else "distance_sensor")

    def newest_age_s(self, now_s: float) -> float:
        times = [t for _, t in self._beams.values()]
        if self._lidar is not None:
            times.append(self._lidar[1])
        return now_s - max(times) if times else math.inf
