"""ArduPilot's proximity library as a companion sees it: 8 horizontal faces, re-streamed.

Follows ArduPilot 4.7 (``libraries/AP_Proximity/AP_Proximity_MAV.cpp``,
``AP_Proximity_Boundary_3D.cpp``, ``libraries/GCS_MAVLink/GCS_Common.cpp`` ``send_proximity``),
middle layer only (every horizontal reading lands there):

* DISTANCE_SENSOR in (``PRX1_TYPE 2``), orientation 0-7: readings with the same ``time_boot_ms``
  (and less than 50 ms apart) form one sweep, kept aside and moved onto the faces when the next
  sweep starts, so the last sweep before a pause is never applied; a reading is kept if
  ``min <= current <= max`` (a reading *at* max counts). Orientation 24 is the upward reading.
* OBSTACLE_DISTANCE in: every face is reset, then set to the nearest valid slot in it (0,
  UINT16_MAX, below min or above max are not valid), whatever the frame field says.
* A face not updated for more than 1 s is dropped; that is checked every 0.75 s.
* The sensor is healthy while a horizontal or an upward reading came in the last 0.5 s; when it
  is not, no horizontal DISTANCE_SENSOR goes out at all.
* Out (ids 10-17, orientation = face): a valid face at its distance; a face without a distance
  at ``max_distance`` (indistinguishable from "nothing there"), but only on a channel that has
  already been sent that face valid once; nothing at all when no face is valid. Id 19 facing up
  while the upward reading is fresh. Distances go through float32 metres and are truncated back
  to centimetres, so 20 cm goes out as 19. Type LASER, covariance, both FOVs and signal quality 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rover_iba.mavlink import dialect as d
from rover_iba.mavlink.dialect import MAVMessage, mavlink

SECTORS = 8
TIMEOUT_S = 0.5                 # PROXIMITY_MAV_TIMEOUT_MS
SWEEP_GAP_S = 0.05              # PROXIMITY_TIMESTAMP_MSG_TIMEOUT_MS
FACE_RESET_S = 1.0              # PROXIMITY_FACE_RESET_MS
FACE_CHECK_S = 0.75             # PROXIMITY_BOUNDARY_3D_TIMEOUT_MS
_F32 = np.float32


def _m(cm: float) -> float:
    """Centimetres as ArduPilot keeps them: float32 metres."""
    return float(_F32(cm) * _F32(0.01))


def _cm(m: float) -> int:
    """Float32 metres back to the uint16 centimetres ArduPilot sends (truncated)."""
    return max(0, min(65535, int(_F32(m) * _F32(100.0))))


def face_of(yaw_deg: float) -> int:
    """The face a bearing falls in (``AP_Proximity_Boundary_3D::get_face``)."""
    return int(((yaw_deg + 22.5) % 360.0) // 45.0) % SECTORS


@dataclass
class Proximity:
    """One proximity sensor's boundary (the middle layer) and its health."""

    min_m: float = 0.0
    max_m: float = 0.0
    distance_m: list[float | None] = field(default_factory=lambda: [None] * SECTORS)
    face_t_s: list[float] = field(default_factory=lambda: [-math.inf] * SECTORS)
    last_update_s: float | None = None
    up_m: float = 0.0
    up_t_s: float | None = None
    _sweep: list[float] = field(default_factory=lambda: [math.inf] * SECTORS)
    _sweep_stamp: int | None = None
    _last_check_s: float = -math.inf

    # --- in ----------------------------------------------------------------------------------------

    def _set_face(self, face: int, distance_m: float, now_s: float) -> None:
        self.distance_m[face] = distance_m
        self.face_t_s[face] = now_s

    def distance_sensor(self, msg: MAVMessage, now_s: float) -> None:
        """A DISTANCE_SENSOR from a companion (``AP_Proximity_MAV::handle_distance_sensor_msg``)."""
        orientation = int(msg.orientation)
        if orientation <= mavlink.MAV_SENSOR_ROTATION_YAW_315:
            previous = self.last_update_s
            self.last_update_s = now_s
            stamp = int(msg.time_boot_ms)
            if stamp != self._sweep_stamp or previous is None or now_s - previous > SWEEP_GAP_S:
                for face, dist in enumerate(self._sweep):
                    if dist < math.inf:
                        self._set_face(face, dist, now_s)
                self._sweep = [math.inf] * SECTORS
            self._sweep_stamp = stamp
            distance = _m(msg.current_distance)
            self.min_m, self.max_m = _m(msg.min_distance), _m(msg.max_distance)
            face = face_of(orientation * 45.0)
            if self.min_m <= distance <= self.max_m:
                self._sweep[face] = min(self._sweep[face], distance)
        if orientation == d.ORIENTATION_UP:
            self.up_m = _m(msg.current_distance)
            self.up_t_s = now_s

    def obstacle_distance(self, msg: MAVMessage, now_s: float) -> None:
        """An OBSTACLE_DISTANCE (``AP_Proximity_MAV::handle_obstacle_distance_msg``)."""
        increment = float(msg.increment_f) if msg.increment_f else float(msg.increment)
        if increment == 0 or not math.isfinite(increment):
            return
        count = min(int(360.0 / abs(increment) + 0.5), 72)
        self.min_m, self.max_m = _m(msg.min_distance), _m(msg.max_distance)
        self.last_update_s = now_s
        self.distance_m = [None] * SECTORS
        nearest: dict[int, float] = {}
        offset = float(msg.angle_offset) % 360.0
        for j in range(count):
            cm = int(msg.distances[j])
            if cm == 0 or cm == 65535 or cm < msg.min_distance or cm > msg.max_distance:
                continue
            face = face_of((j * increment + offset) % 360.0)
            nearest[face] = min(nearest.get(face, math.inf), _m(cm))
        for face, dist in nearest.items():
            self._set_face(face, dist, now_s)

    def own_sensor(self, ranges_m: list[float], min_m: float, max_m: float, now_s: float) -> None:
        """The simulator's own 8-sector sensor (``PRX1_TYPE 10``, ``AP_Proximity_SITL``): every
        face gets a distance, max range when nothing is in range; an unknown (NaN, a dropped
        reading) leaves the face as it was, to expire after 1 s. Upward, ArduPilot's SITL sensor
        reports the distance to the fence's ceiling; here nothing is above: max range."""
        self.min_m, self.max_m = min_m, max_m
        self.last_update_s = now_s
        self.up_m, self.up_t_s = max_m, now_s
        for face, r in enumerate(ranges_m[:SECTORS]):
            if not math.isnan(r):
                self._set_face(face, min(max(r, min_m), max_m), now_s)

    # --- time and out ---------------------------------------------------------------------------

    def update(self, now_s: float) -> None:
        """Drop faces not updated for more than 1 s (checked every 0.75 s)."""
        if now_s - self._last_check_s < FACE_CHECK_S:
            return
        self._last_check_s = now_s
        for face in range(SECTORS):
            if self.distance_m[face] is not None and now_s - self.face_t_s[face] > FACE_RESET_S:
                self.distance_m[face] = None

    def healthy(self, now_s: float) -> bool:
        return any(t is not None and now_s - t <= TIMEOUT_S for t in (self.last_update_s, self.up_t_s))

    def messages(self, now_s: float, time_boot_ms: int, ever_valid: set[int]) -> list[MAVMessage]:
        """What one channel is sent now (``ever_valid``: that channel's faces sent valid once)."""
        out: list[MAVMessage] = []
        lo, hi = _cm(self.min_m), _cm(self.max_m)
        if self.healthy(now_s) and any(x is not None for x in self.distance_m):
            for face, dist in enumerate(self.distance_m):
                if dist is not None:
                    ever_valid.add(face)
                elif face not in ever_valid:
                    continue
                out.append(_message(time_boot_ms, lo, hi, _cm(self.max_m if dist is None else dist),
                                    d.PROXIMITY_ID_FIRST + face, face))
        if self.up_t_s is not None and now_s - self.up_t_s <= TIMEOUT_S:
            out.append(_message(time_boot_ms, lo, hi, _cm(self.up_m), d.PROXIMITY_ID_UP, d.ORIENTATION_UP))
        return out


def _message(time_boot_ms: int, lo: int, hi: int, cm: int, sensor_id: int, orientation: int) -> MAVMessage:
    return mavlink.MAVLink_distance_sensor_message(
        time_boot_ms, lo, hi, cm, mavlink.MAV_DISTANCE_SENSOR_LASER, sensor_id, orientation, 0,
        horizontal_fov=0.0, vertical_fov=0.0, quaternion=(0, 0, 0, 0), signal_quality=0)
