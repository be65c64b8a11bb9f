"""One range picture from whatever range messages the vehicle sends, with the age of each reading.

Sources (shared/reference/ardupilot-rover-mavlink.md):

* DISTANCE_SENSOR: a rangefinder (id = instance, its orientation) or one of ArduPilot's 8
  proximity sectors (ids 10-17, orientation = sector). Each (component, id) is one beam.
* OBSTACLE_DISTANCE: up to 72 slots from a lidar (bridge), body or north frame.

A lidar is the denser source, so while an OBSTACLE_DISTANCE is fresh the picture is built from
it alone (ArduPilot's proximity sectors are then derived from the same lidar and add nothing);
otherwise from the DISTANCE_SENSOR beams. Every reading older than ``max_age_s`` is left out;
what cannot be used is dropped and counted by reason, never passed on.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from rover_iba.mavlink.codec import (
    BeamReading,
    beam_from_distance_sensor,
    beams_from_obstacle_distance,
    scan_from_beams,
)
from rover_iba.mavlink.dialect import MAVMessage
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
        beams, dropped, why = beams_from_obstacle_distance(msg, yaw_rad)
        if dropped:
            self.dropped["obstacle_distance: slot below minimum"] += dropped
        if not beams:
            self.dropped[f"obstacle_distance: {why or 'no valid slot'}"] += 1
            return False
        self._lidar = (beams, t_s)
        self.accepted += 1
        return True

    def snapshot(self, now_s: float) -> RangeSnapshot | None:
        """The freshest usable picture, or None when no reading is young enough."""
        if self._lidar is not None and now_s - self._lidar[1] <= self.max_age_s:
            beams, t = self._lidar
            return RangeSnapshot(scan_from_beams(sorted(beams, key=lambda b: b.bearing_rad)), t, t,
                                 "obstacle_distance")
        fresh = [(b, t) for b, t in self._beams.values() if now_s - t <= self.max_age_s]
        if not fresh:
            return None
        fresh.sort(key=lambda bt: bt[0].bearing_rad)
        times = [t for _, t in fresh]
        return RangeSnapshot(scan_from_beams([b for b, _ in fresh]), max(times), min(times), "distance_sensor")

    def newest_age_s(self, now_s: float) -> float:
        times = [t for _, t in self._beams.values()]
        if self._lidar is not None:
            times.append(self._lidar[1])
        return now_s - max(times) if times else math.inf
