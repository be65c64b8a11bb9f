"""The ``scan`` topic: the obstacle points a rover senses now, compact and rate-limited. Sans-IO.

    rover-iba/<id>/scan   out, QoS 0, not retained, at most SCAN_MAX_RATE_HZ (wall time)

One JSON object (docs/mqtt.md, ``scan``)::

    {"t_s": 41.25, "x_m": 12.31, "y_m": -0.42, "heading_deg": 3.5, "max_range_m": 12.0,
     "beams": 72, "returns": 9, "step": 1, "points": [[17.03, -4.12], [17.05, -3.9], ...]}

``points`` are the finite returns of the current range picture, each turned into local NED
(north, east) metres with the pose it was read at, 1 cm resolution. ``beams`` is how many
beams the picture has, ``returns`` how many of them saw something; ``step`` > 1 says every
step-th return was kept so that the payload stays within :data:`SCAN_MAX_BYTES` (the picture
of a 72-beam lidar always fits whole). Without a fresh picture or a pose, ``points`` is empty
and ``beams`` 0, so a viewer clears what it drew.

:data:`SCAN_MAX_BYTES` is 1800, below the 4 kB the fleet map asks for, because the shipped
broker config (configs/mosquitto/mosquitto.conf) drops packets over 2048 bytes and disconnects
the sender: a scan over it would knock the rover off the broker.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from rover_iba.types import Pose2D, RangeScan

SCAN_MAX_BYTES = 1800       # payload; the topic and MQTT header fit in the broker's 2048
SCAN_MAX_RATE_HZ = 2.0
_MIN_BUDGET_BYTES = 256


def scan_points(pose: Pose2D, scan: RangeScan) -> list[tuple[float, float]]:
    """Every finite return of ``scan`` as a local NED (north, east) point, in beam order.
    Bearings are body-frame, clockwise from the nose, as the planners read them."""
    r = np.asarray(scan.range_m, dtype=np.float64)
    hit = np.isfinite(r)
    angle = pose.yaw_rad + np.asarray(scan.bearing_rad, dtype=np.float64)[hit]
    north = pose.x_m + r[hit] * np.cos(angle)
    east = pose.y_m + r[hit] * np.sin(angle)
    return list(zip(north.tolist(), east.tolist(), strict=True))


def _round(v: float, digits: int) -> float | None:
    return round(v, digits) if math.isfinite(v) else None


def scan_payload(t_s: float, pose: Pose2D | None, scan: RangeScan | None,
                 max_bytes: int = SCAN_MAX_BYTES) -> bytes:
    """The ``scan`` payload for this instant, never over ``max_bytes``: every step-th return
    for the smallest step that fits."""
    if max_bytes < _MIN_BUDGET_BYTES:
        raise ValueError(f"a scan needs at least {_MIN_BUDGET_BYTES} bytes, got {max_bytes}")
    head: dict[str, Any] = {"t_s": _round(t_s, 3), "x_m": None, "y_m": None, "heading_deg": None,
                            "max_range_m": None, "beams": 0, "returns": 0, "step": 1}
    points: list[list[float]] = []
    if pose is not None and scan is not None and all(math.isfinite(v) for v in (pose.x_m, pose.y_m, pose.yaw_rad)):
        head.update(x_m=round(pose.x_m, 2), y_m=round(pose.y_m, 2),
                    heading_deg=round(math.degrees(pose.yaw_rad) % 360.0, 1), beams=len(scan))
        limits = np.asarray(scan.max_range_m, dtype=np.float64)
        limits = limits[np.isfinite(limits)]
        if limits.size:
            head["max_range_m"] = round(float(limits.max()), 2)
        points = [[round(n, 2), round(e, 2)] for n, e in scan_points(pose, scan)
                  if math.isfinite(n) and math.isfinite(e)]
        head["returns"] = len(points)
    if not points:
        return _encode({**head, "points": []})
    for step in range(1, len(points) + 1):
        payload = _encode({**head, "step": step, "points": points[::step]})
        if len(payload) <= max_bytes:
            return payload
    return _encode({**head, "step": 0, "points": []})   # not even one point fits: none, and say so


def _encode(doc: dict[str, Any]) -> bytes:
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()


class ScanSchedule:
    """When the next scan may go out: never two within ``1 / rate_hz`` seconds (wall time, so
    the broker's load is the same whatever the SITL's --speedup). ``rate_hz`` 0 turns it off."""

    def __init__(self, rate_hz: float = SCAN_MAX_RATE_HZ) -> None:
        if not 0.0 <= rate_hz <= SCAN_MAX_RATE_HZ or not math.isfinite(rate_hz):
            raise ValueError(f"scan rate must be 0-{SCAN_MAX_RATE_HZ:g} Hz, got {rate_hz!r}")
        self.period_s = math.inf if rate_hz == 0.0 else 1.0 / rate_hz
        self._last_s = -math.inf

    def due(self, now_s: float) -> bool:
        """True when a scan may go out at ``now_s`` (and counts it as sent)."""
        if self.period_s == math.inf or now_s - self._last_s < self.period_s:
            return False
        self._last_s = now_s
        return True

    def next_s(self) -> float:
        """The earliest time the next scan may go out."""
        return self._last_s + self.period_s
