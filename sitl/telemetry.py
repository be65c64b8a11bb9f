"""Telemetry messages built from the simulated vehicle, one builder per message id.

Field conventions are ArduPilot's (GCS_Common.cpp): SYS_STATUS sensor bits including the
pre-arm bit, GLOBAL_POSITION_INT in degE7 / mm / cm/s / cdeg, GPS_RAW_INT fix 3 after the
GPS fix, LOCAL_POSITION_NED only once the EKF has an origin, EKF_STATUS_REPORT flags that go
from UNINITIALIZED through relative to absolute horizontal position. Ranges use the shared
codec (rover_iba.mavlink.codec) so the service decodes exactly what is encoded here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from rover_iba.config import RoverConfig
from rover_iba.kinematics import VehicleState
from rover_iba.mavlink import dialect as d
from rover_iba.mavlink.codec import (
    GuidedTarget,
    TargetKind,
    attitude_message,
    bearing_orientation,
    distance_sensor_message,
    local_position_ned_message,
    obstacle_distance_message,
    proximity_messages,
    sector_minimum,
)
from rover_iba.mavlink.dialect import MAVMessage, RoverMode, mavlink
from rover_iba.types import Pose2D, RangeScan
from rover_iba.world import World
from sitl.mission import MissionStore
from sitl.sensor_faults import SensorFaults

M = mavlink


class Autopilot(Protocol):
    """What the telemetry reads of the simulated autopilot (``sitl.autopilot.Autopilot``), so
    that this module depends on no autopilot module and the autopilot can import it."""

    t_s: float
    config: RoverConfig
    world: World
    mission: MissionStore
    faults: SensorFaults
    state: VehicleState
    target: GuidedTarget | None
    mode: RoverMode
    armed: bool
    ready: bool
    origin_set: bool
    gps_used: bool
    failsafe_gcs: bool
    ekf_failsafe: bool
    sensor_kind: str

    @property
    def time_boot_ms(self) -> int: ...

    @property
    def pose(self) -> Pose2D: ...

    def latlon(self, north_m: float, east_m: float) -> tuple[float, float]: ...

    def reported_pose(self) -> tuple[Pose2D, float]: ...

    def scan(self) -> RangeScan: ...

    def prearm_failure(self) -> str | None: ...

    def home_position(self) -> MAVMessage: ...

    def gps_global_origin(self) -> MAVMessage: ...

    def autopilot_version(self) -> MAVMessage: ...


UNIX_AT_IMPORT_S = time.time()  # the simulated wall-clock epoch; replaced by the server at start
_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK)


class SimEpoch:
    """Unix time at simulated t = 0, so every absolute timestamp follows simulated time."""

    unix_s: float = UNIX_AT_IMPORT_S


def unix_usec(ap: Autopilot) -> int:
    return int((SimEpoch.unix_s + ap.t_s) * 1e6)


def heartbeat(ap: Autopilot) -> list[MAVMessage]:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if ap.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if ap.mode is RoverMode.GUIDED:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif ap.mode is not RoverMode.INITIALISING:
        base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if not ap.ready:
        status = M.MAV_STATE_BOOT
    elif ap.failsafe_gcs or ap.ekf_failsafe:
        status = M.MAV_STATE_CRITICAL
    else:
        status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
    return [M.MAVLink_heartbeat_message(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                        int(ap.mode), status, 3)]


def sys_status(ap: Autopilot) -> list[MAVMessage]:
    present = _SENSORS | (M.MAV_SYS_STATUS_SENSOR_PROXIMITY if ap.sensor_kind == "proximity" else 0)
    health = present | M.MAV_SYS_STATUS_GEOFENCE  # ArduPilot: a fence that is not breached is healthy
    if not ap.gps_used:
        health &= ~(M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS)
    if ap.prearm_failure() is not None:
        health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
    return [M.MAVLink_sys_status_message(present, present, health, 150, 12600, 120, 95, 0, 0, 0, 0, 0, 0)]


def gps_raw_int(ap: Autopilot) -> list[MAVMessage]:
    lat, lon = ap.latlon(ap.pose.x_m, ap.pose.y_m)
    fix = 3 if ap.origin_set else (1 if ap.ready else 0)
    sats = 10 if fix == 3 else 0
    cog = int(math.degrees(ap.pose.yaw_rad) % 360 * 100) if abs(ap.state.speed_mps) > 0.05 else 0
    return [M.MAVLink_gps_raw_int_message(unix_usec(ap), fix, int(lat * 1e7), int(lon * 1e7),
                                          int(ap.world.home.alt_m * 1000), 121, 200,
                                          int(abs(ap.state.speed_mps) * 100), cog, sats)]


def global_position_int(ap: Autopilot) -> list[MAVMessage]:
    if not ap.origin_set:
        return []
    p, v = ap.reported_pose()
    lat, lon = ap.latlon(p.x_m, p.y_m)
    hdg = round(math.degrees(p.yaw_rad) % 360 * 100) % 36000
    return [M.MAVLink_global_position_int_message(
        ap.time_boot_ms, int(lat * 1e7), int(lon * 1e7), int(ap.world.home.alt_m * 1000), 0,
        int(v * math.cos(p.yaw_rad) * 100), int(v * math.sin(p.yaw_rad) * 100), 0, hdg)]


def local_position_ned(ap: Autopilot) -> list[MAVMessage]:
    if not ap.origin_set:
        return []
    pose, speed = ap.reported_pose()
    return [local_position_ned_message(ap.time_boot_ms, pose, speed)]


def attitude(ap: Autopilot) -> list[MAVMessage]:
    return [attitude_message(ap.time_boot_ms, ap.pose.yaw_rad, ap.state.yaw_rate_radps)]


def vfr_hud(ap: Autopilot) -> list[MAVMessage]:
    hdg = int(math.degrees(ap.pose.yaw_rad) % 360)
    speed = abs(ap.state.speed_mps)
    throttle = int(min(100, 100 * speed / max(ap.config.vehicle.max_speed_mps, 1e-6)))
    return [M.MAVLink_vfr_hud_message(0.0, speed, hdg, throttle, ap.world.home.alt_m, 0.0)]


def system_time(ap: Autopilot) -> list[MAVMessage]:
    return [M.MAVLink_system_time_message(unix_usec(ap), ap.time_boot_ms)]


def mission_current(ap: Autopilot) -> list[MAVMessage]:
    n = len(ap.mission.items)
    return [M.MAVLink_mission_current_message(ap.mission.current_seq, n, 0, 0)]


def nav_controller_output(ap: Autopilot) -> list[MAVMessage]:
    t = ap.target
    bearing = dist = 0
    if t is not None and t.kind is TargetKind.POSITION:
        dx, dy = t.north_m - ap.pose.x_m, t.east_m - ap.pose.y_m
        bearing = int(math.degrees(math.atan2(dy, dx)))
        dist = int(min(math.hypot(dx, dy), 65535))
    return [M.MAVLink_nav_controller_output_message(0.0, 0.0, int(math.degrees(ap.pose.yaw_rad)), bearing,
                                                    dist, 0.0, 0.0, 0.0)]


def ekf_status_report(ap: Autopilot) -> list[MAVMessage]:
    if not ap.ready:
        flags = d.EKF_UNINITIALIZED
    elif not ap.origin_set:
        flags = d.EKF_ATTITUDE | d.EKF_CONST_POS_MODE
    elif not ap.gps_used:
        flags = (d.EKF_ATTITUDE | d.EKF_VELOCITY_HORIZ | d.EKF_VELOCITY_VERT | d.EKF_POS_HORIZ_REL
                 | d.EKF_POS_VERT_ABS | d.EKF_PRED_POS_HORIZ_REL | d.EKF_CONST_POS_MODE)
    else:
        flags = (d.EKF_ATTITUDE | d.EKF_VELOCITY_HORIZ | d.EKF_VELOCITY_VERT | d.EKF_POS_HORIZ_REL
                 | d.EKF_POS_HORIZ_ABS | d.EKF_POS_VERT_ABS | d.EKF_PRED_POS_HORIZ_REL | d.EKF_PRED_POS_HORIZ_ABS)
    return [M.MAVLink_ekf_status_report_message(flags, 0.02, 0.03, 0.02, 0.05, 0.0, 0.0)]


def distance_sensors(ap: Autopilot) -> list[MAVMessage]:
    """What ArduPilot streams for the configured layout (see sitl.autopilot.sensor_kind)."""
    if ap.faults.ranges_stopped(ap.t_s):
        return []
    scan = ap.scan()
    layout = ap.config.sensors
    lo, hi = float(np.min(scan.min_range_m)), float(np.max(scan.max_range_m))
    if ap.sensor_kind == "rangefinder":
        out = []
        for i, beam in enumerate(layout.beams):
            r = float(scan.range_m[i])
            orient = bearing_orientation(beam.bearing_rad)
            if math.isnan(r) or orient is None:
                continue
            out.append(distance_sensor_message(ap.time_boot_ms, i, orient, r, beam.min_range_m,
                                               beam.max_range_m, beam.fov_rad))
        return out
    # a proximity sensor (or a lidar feeding AP_Proximity): 8 sectors plus the upward one
    sectors = np.asarray(scan.range_m) if ap.sensor_kind == "proximity" else sector_minimum(scan)
    out = proximity_messages(ap.time_boot_ms, sectors, lo, hi)
    out.append(distance_sensor_message(ap.time_boot_ms, d.PROXIMITY_ID_UP, d.ORIENTATION_UP, math.inf, lo, hi, 0.0))
    return out


def obstacle_distance(ap: Autopilot) -> MAVMessage | None:
    """The lidar bridge's message (sent as MAV_COMP_ID_PERIPHERAL at its own rate)."""
    if ap.faults.ranges_stopped(ap.t_s):
        return None
    return obstacle_distance_message(unix_usec(ap), ap.scan())


def _when_origin(build: Callable[[Autopilot], MAVMessage]) -> Callable[[Autopilot], list[MAVMessage] | None]:
    return lambda ap: [build(ap)] if ap.origin_set else None


def _position_target(ap: Autopilot) -> list[MAVMessage]:
    t = ap.target
    vx = vy = 0.0
    if t is not None and t.kind is TargetKind.HEADING_SPEED:
        vx, vy = t.speed_mps * math.cos(t.heading_rad), t.speed_mps * math.sin(t.heading_rad)
    return [M.MAVLink_position_target_local_ned_message(ap.time_boot_ms, M.MAV_FRAME_LOCAL_NED, d.TYPE_MASK_VELOCITY,
                                                        0.0, 0.0, 0.0, vx, vy, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]


def extended_sys_state(ap: Autopilot) -> list[MAVMessage]:
    return [M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, M.MAV_LANDED_STATE_UNDEFINED)]


BUILDERS: dict[int, Callable[[Autopilot], list[MAVMessage] | None]] = {
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: nav_controller_output,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: ekf_status_report,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: distance_sensors,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda ap: [ap.autopilot_version()],
    M.MAVLINK_MSG_ID_HOME_POSITION: _when_origin(lambda ap: ap.home_position()),
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _when_origin(lambda ap: ap.gps_global_origin()),
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _position_target,
}
