"""Pure conversions between pymavlink messages and rover-iba's value types.

Every function here is total and side-effect free: it returns a value or ``None`` (with the
reason where the caller counts drops), and never raises on hostile field values. Frames and
units (``shared/reference/ardupilot-rover-mavlink.md``):

* LOCAL_POSITION_NED and ATTITUDE are already our internal frame (x north, y east, yaw
  clockwise from north), so pose conversion is a copy plus validation.
* DISTANCE_SENSOR carries centimetres; MAV_SENSOR_ORIENTATION 0..7 are yaw 0, 45, ... 315
  degrees clockwise in the body frame, 24/25 up/down (not horizontal, ignored by planners).
* OBSTACLE_DISTANCE: 72 cm slots clockwise from ``angle_offset``; UINT16_MAX unknown,
  ``max_distance + 1`` nothing in range, 0 touching.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rover_iba.mavlink.dialect import (
    ACC_IGNORE,
    BODY_FRAMES,
    GLOBAL_FRAMES,
    LOCAL_FRAMES,
    POS_IGNORE,
    PROXIMITY_ID_FIRST,
    PROXIMITY_SECTORS,
    TYPE_MASK_VELOCITY_YAW_RATE,
    UINT16_MAX,
    VEL_IGNORE,
    YAW_IGNORE,
    YAW_RATE_IGNORE,
    MAVMessage,
    mavlink,
)
from rover_iba.mavlink.geodesy import ned_from_latlon
from rover_iba.types import FloatArray, Pose2D, RangeScan, VelocityCommand, wrap_angle

SECTOR_RAD = math.radians(45.0)


def _finite(*values: float) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in values)


# --- pose ------------------------------------------------------------------------------------

def pose_from_local_position_ned(msg: MAVMessage, yaw_rad: float) -> Pose2D | None:
    """LOCAL_POSITION_NED plus the latest ATTITUDE yaw; None if any field is not finite."""
    x, y = msg.x, msg.y
    if not _finite(x, y, yaw_rad) or abs(x) > 1e6 or abs(y) > 1e6:
        return None
    return Pose2D(float(x), float(y), wrap_angle(float(yaw_rad)))


def local_position_ned_message(time_boot_ms: int, pose: Pose2D, speed_mps: float) -> MAVMessage:
    vn = speed_mps * math.cos(pose.yaw_rad)
    ve = speed_mps * math.sin(pose.yaw_rad)
    return mavlink.MAVLink_local_position_ned_message(time_boot_ms, pose.x_m, pose.y_m, 0.0, vn, ve, 0.0)


def attitude_message(time_boot_ms: int, yaw_rad: float, yaw_rate_radps: float) -> MAVMessage:
    return mavlink.MAVLink_attitude_message(time_boot_ms, 0.0, 0.0, wrap_angle(yaw_rad), 0.0, 0.0, yaw_rate_radps)


# --- ranges ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class BeamReading:
    """One horizontal range reading in the body frame (bearing clockwise from the nose).

    ``range_m`` is finite for a return, ``inf`` for nothing within ``max_range_m``.
    """

    bearing_rad: float
    fov_rad: float
    range_m: float
    min_range_m: float
    max_range_m: float


def orientation_bearing_rad(orientation: int) -> float | None:
    """Body-frame bearing of a MAV_SENSOR_ORIENTATION, or None if it is not a horizontal yaw."""
    if isinstance(orientation, int) and 0 <= orientation <= 7:
        return wrap_angle(orientation * SECTOR_RAD)
    return None


def bearing_orientation(bearing_rad: float) -> int | None:
    """The MAV_SENSOR_ORIENTATION for a bearing that is a multiple of 45 degrees."""
    k = bearing_rad / SECTOR_RAD
    if abs(k - round(k)) > 1e-6:
        return None
    return round(k) % 8


def _cm(range_m: float, min_cm: int, max_cm: int) -> int:
    return int(min(max(round(range_m * 100.0), min_cm), max_cm))


def distance_sensor_message(time_boot_ms: int, sensor_id: int, orientation: int, range_m: float,
                            min_range_m: float, max_range_m: float, fov_rad: float) -> MAVMessage:
    """A reading as ArduPilot sends it; nothing in range is reported as max_distance."""
    min_cm = round(min_range_m * 100)
    max_cm = min(round(max_range_m * 100), UINT16_MAX - 1)
    current = max_cm if not math.isfinite(range_m) else _cm(range_m, min_cm, max_cm)
    return mavlink.MAVLink_distance_sensor_message(
        time_boot_ms, min_cm, max_cm, current, mavlink.MAV_DISTANCE_SENSOR_LASER, sensor_id,
        orientation, 0, horizontal_fov=fov_rad, vertical_fov=0.0, quaternion=(0, 0, 0, 0),
        signal_quality=0)


def beam_from_distance_sensor(msg: MAVMessage) -> tuple[BeamReading | None, str]:
    """A DISTANCE_SENSOR as a beam, or (None, reason) when it must be dropped.

    A reading at or beyond max_distance means nothing in range (inf); below min_distance is
    invalid. A missing horizontal_fov defaults to the 45 degrees of a proximity sector.
    """
    bearing = orientation_bearing_rad(msg.orientation)
    if bearing is None:
        return None, "not horizontal"
    lo, hi, cur = msg.min_distance, msg.max_distance, msg.current_distance
    if not (isinstance(lo, int) and isinstance(hi, int) and isinstance(cur, int)) or hi <= lo or hi <= 0:
        return None, "bad limits"
    if cur < lo:
        return None, "below minimum"
    fov = getattr(msg, "horizontal_fov", 0.0)
    if not _finite(fov) or fov <= 0.0 or fov > 2 * math.pi:
        fov = SECTOR_RAD
    rng = math.inf if cur >= hi else cur / 100.0
    return BeamReading(bearing, float(fov), rng, lo / 100.0, hi / 100.0), ""


def sector_minimum(scan: RangeScan, sectors: int = PROXIMITY_SECTORS) -> FloatArray:
    """Collapse a dense scan into ArduPilot's proximity sectors (nearest valid return in each).

    A sector with a return reports it; one whose readings are all free reports inf; one with
    no valid reading at all reports nan.
    """
    width = 2 * math.pi / sectors
    idx = np.round(np.asarray(scan.bearing_rad) / width).astype(np.int64) % sectors
    r = np.asarray(scan.range_m)
    finite = np.where(np.isfinite(r), r, np.inf)
    out = np.full(sectors, np.inf)
    np.minimum.at(out, idx, finite)
    any_free = np.zeros(sectors, dtype=bool)
    np.logical_or.at(any_free, idx, np.isposinf(r))
    return np.where(np.isfinite(out) | any_free, out, np.nan)


def proximity_messages(time_boot_ms: int, sector_ranges_m: FloatArray, min_range_m: float,
                       max_range_m: float) -> list[MAVMessage]:
    """8 DISTANCE_SENSOR messages (ids 10-17, orientation = sector); invalid sectors are skipped."""
    return [distance_sensor_message(time_boot_ms, PROXIMITY_ID_FIRST + k, k, float(r), min_range_m,
                                    max_range_m, SECTOR_RAD)
            for k, r in enumerate(sector_ranges_m) if not math.isnan(r)]


def obstacle_distance_message(time_usec: int, scan: RangeScan) -> MAVMessage | None:
    """An evenly spaced scan (at most 72 beams) as OBSTACLE_DISTANCE in MAV_FRAME_BODY_FRD."""
    n = len(scan)
    if n == 0 or n > 72:
        return None
    step_deg = 360.0 / n
    min_cm = round(float(np.min(scan.min_range_m)) * 100)
    max_cm = min(round(float(np.max(scan.max_range_m)) * 100), UINT16_MAX - 2)
    distances = [UINT16_MAX] * 72
    for i, r in enumerate(scan.range_m):
        if math.isnan(r):
            continue
        distances[i] = max_cm + 1 if math.isinf(r) else _cm(float(r), min_cm, max_cm)
    increment = round(step_deg) if abs(step_deg - round(step_deg)) < 1e-9 and step_deg < 256 else 0
    return mavlink.MAVLink_obstacle_distance_message(
        time_usec, mavlink.MAV_DISTANCE_SENSOR_LASER, distances, increment, min_cm, max_cm,
        increment_f=step_deg, angle_offset=math.degrees(float(scan.bearing_rad[0])),
        frame=mavlink.MAV_FRAME_BODY_FRD)


def beams_from_obstacle_distance(msg: MAVMessage, yaw_rad: float) -> tuple[list[BeamReading], int, str]:
    """OBSTACLE_DISTANCE as body-frame beams: (beams, invalid slot count, reason if none usable).

    Every slot of the sweep (360 / increment of them, at most 72) becomes a beam, so the scan
    keeps its length from one message to the next: UINT16_MAX (unknown) and invalid values
    (below min_distance, or above max_distance + 1, which only "no obstacle" may use) are NaN,
    the invalid ones counted. increment_f wins when non-zero. A north-aligned frame
    (MAV_FRAME_GLOBAL or LOCAL_NED) is rotated into the body frame with the vehicle's yaw.
    """
    inc = msg.increment_f if _finite(msg.increment_f) and msg.increment_f > 0 else float(msg.increment)
    if not _finite(inc) or inc <= 0.0:
        return [], 0, "no increment"
    lo, hi = msg.min_distance, msg.max_distance
    if hi <= lo or hi <= 0:
        return [], 0, "bad limits"
    offset = msg.angle_offset if _finite(msg.angle_offset) else math.nan
    if math.isnan(offset):
        return [], 0, "bad angle_offset"
    if msg.frame in (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_NED):
        rotate = 0.0
    elif msg.frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_LOCAL_NED):
        if not _finite(yaw_rad):
            return [], 0, "no yaw for a north-aligned scan"
        rotate = -yaw_rad
    else:
        return [], 0, "unsupported frame"
    count = min(len(msg.distances), math.floor(360.0 / inc + 1e-9))
    fov = math.radians(inc)
    beams: list[BeamReading] = []
    invalid = 0
    for i in range(count):
        d = msg.distances[i]
        if d == UINT16_MAX:
            rng = math.nan
        elif d == 0:
            rng = 0.0
        elif d == hi + 1:
            rng = math.inf
        elif lo <= d <= hi:
            rng = d / 100.0
        else:
            invalid += 1
            rng = math.nan
        bearing = wrap_angle(math.radians(offset + i * inc) + rotate)
        beams.append(BeamReading(bearing, fov, rng, lo / 100.0, hi / 100.0))
    if all(math.isnan(b.range_m) for b in beams):
        return [], invalid, "no valid slot"
    return beams, invalid, ""


# --- guided targets --------------------------------------------------------------------------

class TargetKind(enum.Enum):
    HEADING_SPEED = "heading_speed"     # drive at speed_mps toward heading_rad
    TURN_RATE_SPEED = "turn_rate_speed"  # drive at speed_mps (sign = direction) turning at yaw_rate
    POSITION = "position"               # drive to (north_m, east_m)


@dataclass(frozen=True)
class GuidedTarget:
    kind: TargetKind
    speed_mps: float = 0.0
    heading_rad: float = 0.0
    yaw_rate_radps: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0


def _target_from_fields(type_mask: int, vx: float, vy: float, yaw: float, yaw_rate: float,
                        body_yaw: float | None, speed_max_mps: float,
                        position: tuple[float, float] | None) -> tuple[GuidedTarget | None, str]:
    """The type_mask logic of GCS_MAVLINK_Rover::handle_set_position_target_local_ned."""
    pos_ignore = bool(type_mask & POS_IGNORE)
    vel_ignore = bool(type_mask & VEL_IGNORE)
    acc_ignore = bool(type_mask & ACC_IGNORE)
    yaw_ignore = bool(type_mask & YAW_IGNORE)
    rate_ignore = bool(type_mask & YAW_RATE_IGNORE)
    if not acc_ignore:
        return None, "acceleration not ignored"
    if not pos_ignore:
        if position is None:
            return None, "bad position"
        return GuidedTarget(TargetKind.POSITION, north_m=position[0], east_m=position[1]), ""
    speed = heading = rate = 0.0
    if not vel_ignore:
        if not _finite(vx, vy):
            return None, "non-finite velocity"
        speed = min(math.hypot(vx, vy), speed_max_mps)
        heading = math.atan2(vy, vx) + (body_yaw or 0.0)
    if not yaw_ignore:
        if not _finite(yaw):
            return None, "non-finite yaw"
        heading = yaw + (body_yaw or 0.0)
    if not rate_ignore:
        if not _finite(yaw_rate):
            return None, "non-finite yaw rate"
        rate = yaw_rate
    direction = -1.0 if (not vel_ignore and (not yaw_ignore or not rate_ignore) and vx < 0) else 1.0
    if not vel_ignore and rate_ignore:
        return GuidedTarget(TargetKind.HEADING_SPEED, speed_mps=direction * speed,
                            heading_rad=wrap_angle(heading)), ""
    if not vel_ignore and yaw_ignore:
        return GuidedTarget(TargetKind.TURN_RATE_SPEED, speed_mps=direction * speed, yaw_rate_radps=rate), ""
    if not yaw_ignore and rate_ignore:
        return GuidedTarget(TargetKind.HEADING_SPEED, heading_rad=wrap_angle(heading)), ""
    if yaw_ignore and not rate_ignore:
        return GuidedTarget(TargetKind.TURN_RATE_SPEED, yaw_rate_radps=rate), ""
    return None, "nothing to consume"


def guided_target_from_local(msg: MAVMessage, pose: Pose2D, speed_max_mps: float) -> tuple[GuidedTarget | None, str]:
    """SET_POSITION_TARGET_LOCAL_NED as ArduPilot Rover reads it (None and why when ignored)."""
    frame = msg.coordinate_frame
    if frame not in LOCAL_FRAMES:
        return None, "unsupported frame"
    body_yaw = pose.yaw_rad if frame in BODY_FRAMES else None
    position: tuple[float, float] | None = None
    if _finite(msg.x, msg.y) and abs(msg.x) < 1e6 and abs(msg.y) < 1e6:
        if frame in BODY_FRAMES:
            c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
            position = (pose.x_m + msg.x * c - msg.y * s, pose.y_m + msg.x * s + msg.y * c)
        elif frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            position = (pose.x_m + msg.x, pose.y_m + msg.y)
        else:
            position = (float(msg.x), float(msg.y))
    return _target_from_fields(msg.type_mask, msg.vx, msg.vy, msg.yaw, msg.yaw_rate, body_yaw,
                               speed_max_mps, position)


def guided_target_from_global(msg: MAVMessage, origin_lat_deg: float, origin_lon_deg: float,
                              speed_max_mps: float) -> tuple[GuidedTarget | None, str]:
    """SET_POSITION_TARGET_GLOBAL_INT as ArduPilot Rover reads it."""
    if msg.coordinate_frame not in GLOBAL_FRAMES:
        return None, "unsupported frame"
    position: tuple[float, float] | None = None
    if abs(msg.lat_int) <= 900_000_000 and abs(msg.lon_int) <= 1_800_000_000:
        position = ned_from_latlon(origin_lat_deg, origin_lon_deg, msg.lat_int * 1e-7, msg.lon_int * 1e-7)
    return _target_from_fields(msg.type_mask, msg.vx, msg.vy, msg.yaw, msg.yaw_rate, None,
                               speed_max_mps, position)


def setpoint_message(command: VelocityCommand, time_boot_ms: int, target_system: int,
                     target_component: int) -> MAVMessage:
    """A unicycle command as ArduPilot Rover's speed + turn rate target.

    MAV_FRAME_BODY_NED with type_mask 1479 (0x05C7): position, acceleration and yaw ignored;
    Rover drives at vx (negative reverses) while turning at yaw_rate (rad/s, positive clockwise).
    A non-finite command is sent as a stop.
    """
    speed, rate = command.speed_mps, command.yaw_rate_radps
    if not _finite(speed, rate):
        speed, rate = 0.0, 0.0
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, target_system, target_component, mavlink.MAV_FRAME_BODY_NED,
        TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0, speed, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, rate)


def scan_from_beams(beams: Sequence[BeamReading]) -> RangeScan:
    """Beams (in any order) as a RangeScan."""
    return RangeScan.from_sequences([b.bearing_rad for b in beams], [b.fov_rad for b in beams],
                                    [b.range_m for b in beams], [b.min_range_m for b in beams],
                                    [b.max_range_m for b in beams])
