"""One range picture from whatever range messages the vehicle sends, with the age of each reading.

Sources (shared/reference/ardupilot-rover-mavlink.md):

* DISTANCE_SENSOR: a rangefinder (id = instance, its orientation) or one of ArduPilot's 8
  proximity sectors (ids 10-17, orientation = sector). Each (component, id) is one beam.
* OBSTACLE_DISTANCE: up to 72 slots from a lidar (bridge), body or north frame, one per component.

Once a lidar has been heard the picture is the lidar's slots plus every rangefinder; ArduPilot's
proximity sectors are left out from then on, fresh lidar or not, since they are derived from the
same lidar (and a picture that switched between 72 slots and 8 sectors whenever the lidar paused
would make the planner start afresh each time). Without a lidar it is every DISTANCE_SENSOR beam.

Which sources count (issue: a one-off frame must not stop the rover forever): every source heard
before :meth:`RangePicture.seal` (the end of start-up) is required; if one goes silent, its
readings age into NaN and the snapshot's ``oldest_t_s`` says so, so the service stops. A source
first heard later is a candidate: it joins the picture only once it has been heard without a gap
longer than ``max_age_s`` for ``join_s``; a candidate that falls silent first is forgotten with a
note (:meth:`take_notes`), never waited for. Each source keeps its place in the scan once it
counts, so the scan has a stable layout; a reading older than ``max_age_s`` is NaN (unknown).
What cannot be used is dropped and counted by reason, never passed on.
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

JOIN_S = 1.0
Source = tuple[str, int, int]   # ("beam", component, id) or ("lidar", component, 0)


@dataclass(frozen=True)
class RangeSnapshot:
    scan: RangeScan
    newest_t_s: float   # arrival time of the newest reading in the scan
    oldest_t_s: float   # arrival time of the oldest reading in the scan
    source: str         # "obstacle_distance" or "distance_sensor"


def _is_sector(source: Source) -> bool:
    return source[0] == "beam" and PROXIMITY_ID_FIRST <= source[2] < PROXIMITY_ID_FIRST + PROXIMITY_SECTORS


class RangePicture:
    def __init__(self, max_age_s: float = 0.5, join_s: float = JOIN_S) -> None:
        self.max_age_s = max_age_s
        self.join_s = join_s
        self._beams: dict[Source, tuple[BeamReading, float]] = {}
        self._lidars: dict[Source, tuple[list[BeamReading], float]] = {}
        self._members: set[Source] | None = None     # None until sealed: everything counts
        self._candidates: dict[Source, tuple[float, float]] = {}   # first heard, last heard
        self._notes: list[str] = []
        self.accepted = 0
        self.dropped: Counter[str] = Counter()

    # --- incoming -------------------------------------------------------------------------------

    def add_distance_sensor(self, msg: MAVMessage, t_s: float) -> bool:
        beam, why = beam_from_distance_sensor(msg)
        if beam is None:
            if why != "not horizontal":
                self.dropped[f"distance_sensor: {why}"] += 1
            return False
        key: Source = ("beam", int(msg.get_srcComponent()), int(msg.id))
        self._beams[key] = (beam, t_s)
        self._heard(key, t_s)
        self.accepted += 1
        return True

    def add_obstacle_distance(self, msg: MAVMessage, yaw_rad: float, t_s: float) -> bool:
        beams, invalid, why = beams_from_obstacle_distance(msg, yaw_rad)
        if invalid:
            self.dropped["obstacle_distance: slot out of limits"] += invalid
        if not beams:
            self.dropped[f"obstacle_distance: {why or 'no valid slot'}"] += 1
            return False
        key: Source = ("lidar", int(msg.get_srcComponent()), 0)
        if key in self._lidars and len(self._lidars[key][0]) != len(beams):
            self.dropped["obstacle_distance: slot count changed"] += 1
            return False
        self._lidars[key] = (beams, t_s)
        self._heard(key, t_s)
        self.accepted += 1
        return True

    def _heard(self, key: Source, t_s: float) -> None:
        members = self._members
        if members is None or key in members:
            return
        first, last = self._candidates.get(key, (t_s, t_s))
        if t_s - last > self.max_age_s:
            first = t_s                        # a gap: its window starts again
        if t_s - first >= self.join_s:
            members.add(key)
            self._candidates.pop(key, None)
            self._notes.append(f"range source {_name(key)} joined after {self.join_s:g} s of steady readings")
            return
        self._candidates[key] = (first, t_s)

    def seal(self, now_s: float) -> None:
        """Start-up is over: the sources streaming now (heard within ``max_age_s``) are required,
        any other must earn a place, like one first heard later (a frame heard once during a
        long start-up is not a source)."""
        if self._members is not None:
            return
        times = {**{k: t for k, (_, t) in self._beams.items()}, **{k: t for k, (_, t) in self._lidars.items()}}
        self._members = {k for k, t in times.items() if now_s - t <= self.max_age_s}
        self._candidates = {k: (t, t) for k, t in times.items() if k not in self._members}

    def needs_distance_sensor(self) -> bool:
        """Whether DISTANCE_SENSOR carries anything the picture uses: not once sealed with a lidar
        and no rangefinder, since ArduPilot's proximity sectors are then left out (the service
        asks for them slowly; at 20 Hz they would be 160 messages a second for nothing)."""
        members = self._members
        if members is None:
            return True
        return not any(k[0] == "lidar" for k in members) or any(k[0] == "beam" and not _is_sector(k) for k in members)

    def take_notes(self) -> list[str]:
        notes, self._notes = self._notes, []
        return notes

    # --- the picture ----------------------------------------------------------------------------

    def _counted(self, key: Source, now_s: float) -> bool:
        if self._members is None or key in self._members:
            return True
        _, last = self._candidates.get(key, (now_s, -math.inf))
        if now_s - last > self.max_age_s and key in self._candidates:
            del self._candidates[key]          # heard briefly, then silent: forgotten, not waited for
            self.dropped["range source heard briefly, then silent"] += 1
            self._notes.append(f"range source {_name(key)} was heard briefly and fell silent: ignored")
        return False

    def snapshot(self, now_s: float) -> RangeSnapshot | None:
        """The current picture, or None when no reading at all is young enough."""
        lidars = sorted(k for k in self._lidars if self._counted(k, now_s))
        sources: list[tuple[BeamReading, float]] = []
        for key in lidars:
            beams, t = self._lidars[key]
            sources += [(b, t) for b in beams]
        for key, (beam, t) in sorted(self._beams.items()):
            if (lidars and _is_sector(key)) or not self._counted(key, now_s):
                continue
            sources.append((beam, t))
        times = [t for _, t in sources]
        if not sources or now_s - max(times) > self.max_age_s:
            return None
        beams = [b if now_s - t <= self.max_age_s else replace(b, range_m=math.nan) for b, t in sources]
        return RangeSnapshot(scan_from_beams(beams), max(times), min(times),
                             "obstacle_distance" if lidars else "distance_sensor")

    def newest_age_s(self, now_s: float) -> float:
        times = [t for _, t in self._beams.values()] + [t for _, t in self._lidars.values()]
        return now_s - max(times) if times else math.inf


def _name(key: Source) -> str:
    kind, comp, ident = key
    return f"OBSTACLE_DISTANCE from component {comp}" if kind == "lidar" else \
        f"DISTANCE_SENSOR id {ident} from component {comp}"
