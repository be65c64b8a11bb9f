"""Sensor and pose faults for the SITL: what the autopilot reports goes wrong, the world does not.

    rover-iba-sitl ... --sensor-fault false_free:start=20,beams=350-10 --sensor-fault gps_jump:start=30,end=32,value=4

A fault is ``KIND[:key=value,...]`` with ``start`` / ``end`` in simulated seconds (default:
always), counted from the SITL's start or, with ``since=arm``, from the first arming (a test
whose client may be slow to start then still sees the fault while it drives), and, for range
faults, ``beams``: bearings in degrees, ``A-B`` clockwise (``350-10`` is
the front 20 degrees), several separated by ``;``; default all. Kinds:

| kind | what the sensors report | ``value`` |
|---|---|---|
| ``noise`` | every range times (1 + N(0, value)) | sigma as a fraction (default 0.05) |
| ``dropout`` | a reading is missing (unknown) with probability ``value`` | default 0.1 |
| ``stuck`` | the reading at ``start`` forever after | |
| ``false_free`` | nothing in range where there is a wall | |
| ``spurious`` | a short return (``min_range + 0.1`` m) with probability ``value`` | default 0.05 |
| ``stop`` | the range sensor stops sending | |
| ``gps_jump`` | the position jumps ``value`` metres north (EKF glitch) | default 5 |
| ``pose_freeze`` | LOCAL_POSITION_NED repeats its value from ``start`` | |

Ground truth (trajectory, collisions) always uses the true pose and ranges. Pure: the caller
passes time and a random generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rover_iba.types import Pose2D, RangeScan

KINDS = ("noise", "dropout", "stuck", "false_free", "spurious", "stop", "gps_jump", "pose_freeze")
DEFAULT_VALUE = {"noise": 0.05, "dropout": 0.1, "spurious": 0.05, "gps_jump": 5.0}


@dataclass(frozen=True)
class SensorFault:
    kind: str
    start_s: float = 0.0
    end_s: float = math.inf
    value: float = 0.0
    sectors_deg: tuple[tuple[float, float], ...] = ()   # empty: every beam
    since_arm: bool = False      # start/end counted from the first arming, not the SITL's start

    @classmethod
    def parse(cls, spec: str) -> SensorFault:
        kind, _, rest = spec.partition(":")
        kind = kind.strip()
        if kind not in KINDS:
            raise ValueError(f"unknown sensor fault {kind!r} (expected one of {', '.join(KINDS)})")
        values: dict[str, float] = {}
        sectors: list[tuple[float, float]] = []
        since_arm = False
        for part in filter(None, (p.strip() for p in rest.split(","))):
            key, sep, text = part.partition("=")
            try:
                if not sep:
                    raise ValueError
                if key == "beams":
                    for s in text.split(";"):
                        a, b = (float(x) % 360.0 for x in s.split("-"))
                        sectors.append((a, b))
                elif key == "since":
                    if text not in ("boot", "arm"):
                        raise ValueError
                    since_arm = text == "arm"
                elif key in ("start", "end", "value"):
                    v = float(text)
                    if not math.isfinite(v) or v < 0:
                        raise ValueError
                    values[key] = v
                else:
                    raise KeyError(key)
            except KeyError:
                raise ValueError(f"{kind}: unknown key {key!r} (expected start, end, value, beams, since)") from None
            except ValueError:
                raise ValueError(f"{kind}: bad {part!r}") from None
        fault = cls(kind, values.get("start", 0.0), values.get("end", math.inf),
                    values.get("value", DEFAULT_VALUE.get(kind, 0.0)), tuple(sectors), since_arm)
        if fault.end_s <= fault.start_s:
            raise ValueError(f"{kind}: end must be after start")
        return fault

    def active(self, t_s: float, armed_at_s: float | None = None) -> bool:
        """In effect at ``t_s`` (the SITL's time); ``armed_at_s``: when it first armed, if it has."""
        if self.since_arm:
            if armed_at_s is None:
                return False
            t_s -= armed_at_s
        return self.start_s <= t_s < self.end_s

    def beam_mask(self, bearing_rad: np.ndarray) -> np.ndarray:
        if not self.sectors_deg:
            return np.ones(len(bearing_rad), dtype=bool)
        deg = np.degrees(bearing_rad) % 360.0
        mask = np.zeros(len(deg), dtype=bool)
        for a, b in self.sectors_deg:
            mask |= ((deg >= a) & (deg <= b)) if a <= b else ((deg >= a) | (deg <= b))
        return mask


@dataclass
class SensorFaults:
    """The active faults and the little state some keep (stuck readings, the frozen pose)."""

    faults: tuple[SensorFault, ...] = ()
    _stuck: dict[int, np.ndarray] = field(default_factory=dict)
    _frozen: dict[int, tuple[Pose2D, float]] = field(default_factory=dict)
    applied: dict[str, int] = field(default_factory=dict)
    armed_at_s: float | None = None   # the SITL's first arming (faults ``since=arm`` count from it)

    def armed(self, t_s: float) -> None:
        if self.armed_at_s is None:
            self.armed_at_s = t_s

    def _count(self, kind: str) -> None:
        self.applied[kind] = self.applied.get(kind, 0) + 1

    def ranges_stopped(self, t_s: float) -> bool:
        stopped = any(f.kind == "stop" and f.active(t_s, self.armed_at_s) for f in self.faults)
        if stopped:
            self._count("stop")
        return stopped

    def scan(self, scan: RangeScan, t_s: float, rng: np.random.Generator) -> RangeScan:
        """What the sensors report instead of ``scan`` at ``t_s``."""
        r = np.array(scan.range_m, dtype=float)
        changed = False
        for i, f in enumerate(self.faults):
            if f.kind in ("stop", "gps_jump", "pose_freeze") or not f.active(t_s, self.armed_at_s):
                continue
            m = f.beam_mask(np.asarray(scan.bearing_rad))
            if f.kind == "noise":
                finite = m & np.isfinite(r)
                r[finite] = np.maximum(0.0, r[finite] * (1.0 + rng.normal(0.0, f.value, int(finite.sum()))))
            elif f.kind == "dropout":
                r[m & (rng.random(len(r)) < f.value)] = math.nan
            elif f.kind == "stuck":
                held = self._stuck.setdefault(i, r.copy())
                r[m] = held[m]
            elif f.kind == "false_free":
                r[m] = math.inf
            elif f.kind == "spurious":
                hit = m & (rng.random(len(r)) < f.value)
                r[hit] = np.asarray(scan.min_range_m)[hit] + 0.1
            changed = True
            self._count(f.kind)
        return (RangeScan.from_sequences(scan.bearing_rad, scan.fov_rad, r, scan.min_range_m, scan.max_range_m)
                if changed else scan)

    def pose(self, pose: Pose2D, speed_mps: float, t_s: float) -> tuple[Pose2D, float]:
        """The pose and speed the autopilot reports instead of the true ones."""
        for i, f in enumerate(self.faults):
            if not f.active(t_s, self.armed_at_s):
                self._frozen.pop(i, None)
                continue
            if f.kind == "gps_jump":
                pose = Pose2D(pose.x_m + f.value, pose.y_m, pose.yaw_rad)
                self._count(f.kind)
            elif f.kind == "pose_freeze":   # the position holds; the heading (compass) does not
                held, speed_mps = self._frozen.setdefault(i, (pose, speed_mps))
                pose = Pose2D(held.x_m, held.y_m, pose.yaw_rad)
                self._count(f.kind)
        return pose, speed_mps
