"""Telemetry messages built from the simulated vehicle, one builder per message id.

Field conventions are ArduPilot's (GCS_Common.cpp, Rover/GCS_MAVLink_Rover.cpp): HEARTBEAT
base_mode and system_status per mode (sitl/modes.py), SYS_STATUS sensor bits including the
pre-arm bit, GLOBAL_POSITION_INT in degE7 / mm / cm/s / cdeg, NAV_CONTROLLER_OUTPUT only in the
autopilot modes. The boot-time values are those recorded on a genuine ArduRover 4.7 SITL
(tests/fixtures/ardupilot-rover-4.7.json): GPS_RAW_INT fix 0 then 6 (the SITL's GPS reports RTK
fixed), LOCAL_POSITION_NED zeros from shortly after the GPS fix until the origin, EKF_STATUS_REPORT
flags 1024 (uninitialised), 0, 167 (attitude, velocities, vertical position, constant-position
mode), then 831 once the EKF uses GPS. Ranges use the shared codec (rover_iba.mavlink.codec)
so the service decodes exactly what is encoded here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol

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
)
from rover_iba.mavlink.dialect import MAVMessage, RoverMode, mavlink
from rover_iba.types import Pose2D, RangeScan
from rover_iba.world import World
from sitl.mission import MissionStore
from sitl.modes import MODES, base_mode, system_status
from sitl.sensor_faults import SensorFaults

M = mavlink


class BootSchedule(Protocol):
    @property
    def ekf_init_s(self) -> float: ...

    @property
    def aligned_s(self) -> float: ...

    @property
    def gps_fix_s(self) -> float: ...

    @property
    def local_position_s(self) -> float: ...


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
    ekf_failsafe: bool
    sensor_kind: str

    @property
    def failsafe_gcs(self) -> bool: ...

    @property
    def boot(self) -> BootSchedule: ...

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
    return [M.MAVLink_heartbeat_message(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                        base_mode(ap.mode, ap.armed), int(ap.mode),
                                        system_status(ap.mode, ap.failsafe_gcs or ap.ekf_failsafe), 3)]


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
    fix = M.GPS_FIX_TYPE_RTK_FIXED if ap.t_s >= ap.boot.gps_fix_s else M.GPS_FIX_TYPE_NO_GPS
    sats = 10 if fix else 0
    if not fix:
        lat = lon = 0.0
    cog = int(math.degrees(ap.pose.yaw_rad) % 360 * 100) if abs(ap.state.speed_mps) > 0.05 else 0
    return [M.MAVLink_gps_raw_int_message(unix_usec(ap), fix, int(lat * 1e7), int(lon * 1e7),
                                          int(ap.world.home.alt_m * 1000), 121, 200,
                                          int(abs(ap.state.speed_mps) * 100), cog, sats)]


def global_position_int(ap: Autopilot) -> list[MAVMessage]:
    """From the first stream on; before the EKF has an origin ArduPilot reports lat/lon 0."""
    if not ap.origin_set:
        hdg = round(math.degrees(ap.pose.yaw_rad) % 360 * 100) % 36000
        return [M.MAVLink_global_position_int_message(ap.time_boot_ms, 0, 0, 0, 0, 0, 0, 0, hdg)]
    p, v = ap.reported_pose()
    lat, lon = ap.latlon(p.x_m, p.y_m)
    hdg = round(math.degrees(p.yaw_rad) % 360 * 100) % 36000
    return [M.MAVLink_global_position_int_message(
        ap.time_boot_ms, int(lat * 1e7), int(lon * 1e7), int(ap.world.home.alt_m * 1000), 0,
        int(v * math.cos(p.yaw_rad) * 100), int(v * math.sin(p.yaw_rad) * 100), 0, hdg)]


def local_position_ned(ap: Autopilot) -> list[MAVMessage]:
    """Zeros from shortly after the GPS fix until the EKF has an origin, then the EKF's pose."""
    if ap.t_s < ap.boot.local_position_s:
        return []
    if not ap.origin_set:
        return [M.MAVLink_local_position_ned_message(ap.time_boot_ms, 0, 0, 0, 0, 0, 0)]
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
    if not MODES[ap.mode].autopilot:
        return []   # GCS_MAVLINK_Rover::send_nav_controller_output: autopilot modes only
    t = ap.target
    bearing = dist = 0
    if t is not None and t.kind is TargetKind.POSITION:
        dx, dy = t.north_m - ap.pose.x_m, t.east_m - ap.pose.y_m
        bearing = int(math.degrees(math.atan2(dy, dx)))
        dist = int(min(math.hypot(dx, dy), 65535))
    return [M.MAVLink_nav_controller_output_message(0.0, 0.0, int(math.degrees(ap.pose.yaw_rad)), bearing,
                                                    dist, 0.0, 0.0, 0.0)]


def ekf_status_report(ap: Autopilot) -> list[MAVMessage]:
    if ap.t_s < ap.boot.ekf_init_s:
        flags = d.EKF_UNINITIALIZED
    elif ap.t_s < ap.boot.aligned_s:
        flags = 0
    elif not ap.gps_used:
        flags = (d.EKF_ATTITUDE | d.EKF_VELOCITY_HORIZ | d.EKF_VELOCITY_VERT | d.EKF_POS_VERT_ABS
                 | d.EKF_CONST_POS_MODE)
    else:
        flags = (d.EKF_ATTITUDE | d.EKF_VELOCITY_HORIZ | d.EKF_VELOCITY_VERT | d.EKF_POS_HORIZ_REL
                 | d.EKF_POS_HORIZ_ABS | d.EKF_POS_VERT_ABS | d.EKF_PRED_POS_HORIZ_REL | d.EKF_PRED_POS_HORIZ_ABS)
    return [M.MAVLink_ekf_status_report_message(flags, 0.02, 0.03, 0.02, 0.05, 0.0, 0.0)]


def rangefinders(ap: Autopilot) -> list[MAVMessage]:
    """Plain rangefinders (``GCS_MAVLINK::send_distance_sensor``): id = instance, their own
    orientation. The proximity sectors are sitl.proximity's."""
    if ap.faults.ranges_stopped(ap.t_s) or ap.sensor_kind != "rangefinder":
        return []
    scan = ap.scan()
    out = []
    for i, beam in enumerate(ap.config.sensors.beams):
        r = float(scan.range_m[i])
        orient = bearing_orientation(beam.bearing_rad)
        if math.isnan(r) or orient is None:
            continue
        out.append(distance_sensor_message(ap.time_boot_ms, i, orient, r, beam.min_range_m,
                                           beam.max_range_m, beam.fov_rad))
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
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: rangefinders,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda ap: [ap.autopilot_version()],
    M.MAVLINK_MSG_ID_HOME_POSITION: _when_origin(lambda ap: ap.home_position()),
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _when_origin(lambda ap: ap.gps_global_origin()),
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _position_target,
}
