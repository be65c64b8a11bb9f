"""The rest of ArduPilot Rover's default streams: sensors, power, RC and simulator state.

A genuine ArduRover 4.7 SITL sends these at 1 Hz on every channel
(tests/fixtures/ardupilot-rover-4.7.json, ``streams.default_on_B``); their stream groups are
those of ``libraries/GCS_MAVLink/GCS_MAVLink_Parameters.cpp`` (see :data:`sitl.streams.STREAM_GROUPS`).
Nothing in rover-iba reads them; ground stations show them. The values are a vehicle at rest
on level ground with a full 3S battery: accelerometers read 1 g down, gyros the simulated turn
rate, the barometer the home altitude. They are shapes, not sensor models.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from rover_iba.mavlink.dialect import MAVMessage, mavlink
from rover_iba.types import Pose2D

M = mavlink
UINT16_MAX = 65535


class Vehicle(Protocol):
    t_s: float

    @property
    def time_boot_ms(self) -> int: ...

    @property
    def pose(self) -> Pose2D: ...

    @property
    def yaw_rate_radps(self) -> float: ...

    @property
    def home_alt_m(self) -> float: ...

    def latlon(self, north_m: float, east_m: float) -> tuple[float, float]: ...


def _usec(v: Vehicle) -> int:
    return int(v.t_s * 1e6)


def _pressure_hpa(alt_m: float) -> float:
    """ISA pressure at an altitude (the simulated barometer's reading)."""
    return float(1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588)


def ahrs(v: Vehicle) -> list[MAVMessage]:
    return [M.MAVLink_ahrs_message(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]


def ahrs2(v: Vehicle) -> list[MAVMessage]:
    lat, lon = v.latlon(v.pose.x_m, v.pose.y_m)
    return [M.MAVLink_ahrs2_message(0.0, 0.0, v.pose.yaw_rad, v.home_alt_m, int(lat * 1e7), int(lon * 1e7))]


def battery_status(v: Vehicle) -> list[MAVMessage]:
    cells = [12600] + [UINT16_MAX] * 9
    return [M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_UNKNOWN, M.MAV_BATTERY_TYPE_UNKNOWN, 32767,
                                             cells, 120, int(v.t_s * 0.33), -1, 95)]


def meminfo(v: Vehicle) -> list[MAVMessage]:
    return [M.MAVLink_meminfo_message(0, UINT16_MAX, 131072)]


def power_status(v: Vehicle) -> list[MAVMessage]:
    return [M.MAVLink_power_status_message(5000, 0, 0)]


def raw_imu(v: Vehicle) -> list[MAVMessage]:
    gyro = int(v.yaw_rate_radps * 1000)   # mrad/s
    return [M.MAVLink_raw_imu_message(_usec(v), 0, 0, -1000, 0, 0, gyro, 200, 0, 400)]


def _scaled_imu(v: Vehicle, cls: Callable[..., MAVMessage]) -> list[MAVMessage]:
    return [cls(v.time_boot_ms, 0, 0, -1000, 0, 0, int(v.yaw_rate_radps * 1000), 200, 0, 400)]


def scaled_pressure(v: Vehicle) -> list[MAVMessage]:
    return [M.MAVLink_scaled_pressure_message(v.time_boot_ms, _pressure_hpa(v.home_alt_m), 0.0, 2500)]


def scaled_pressure2(v: Vehicle) -> list[MAVMessage]:
    return [M.MAVLink_scaled_pressure2_message(v.time_boot_ms, _pressure_hpa(v.home_alt_m), 0.0, 2500)]


def rc_channels(v: Vehicle) -> list[MAVMessage]:
    return [M.MAVLink_rc_channels_message(v.time_boot_ms, 0, *([0] * 18), 0)]


def rc_channels_scaled(v: Vehicle) -> list[MAVMessage]:
    return [M.MAVLink_rc_channels_scaled_message(v.time_boot_ms, 0, *([0] * 8), 0)]


def servo_output_raw(v: Vehicle) -> list[MAVMessage]:
    return [M.MAVLink_servo_output_raw_message(_usec(v) & 0xFFFFFFFF, 0, *([1500] * 8))]


def simstate(v: Vehicle) -> list[MAVMessage]:
    lat, lon = v.latlon(v.pose.x_m, v.pose.y_m)
    return [M.MAVLink_simstate_message(0.0, 0.0, v.pose.yaw_rad, 0.0, 0.0, -9.81, 0.0, 0.0, v.yaw_rate_radps,
                                       int(lat * 1e7), int(lon * 1e7))]


def vibration(v: Vehicle) -> list[MAVMessage]:
    return [M.MAVLink_vibration_message(_usec(v), 0.0, 0.0, 0.0, 0, 0, 0)]


def timesync(v: Vehicle) -> list[MAVMessage]:
    """ArduPilot asks every channel for a TIMESYNC reply every 10 s (tc1 = 0, ts1 = its time in ns)."""
    return [M.MAVLink_timesync_message(0, int(v.t_s * 1e9))]


BUILDERS: dict[int, Callable[[Vehicle], list[MAVMessage] | None]] = {
    M.MAVLINK_MSG_ID_AHRS: ahrs,
    M.MAVLINK_MSG_ID_AHRS2: ahrs2,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    M.MAVLINK_MSG_ID_MEMINFO: meminfo,
    M.MAVLINK_MSG_ID_POWER_STATUS: power_status,
    M.MAVLINK_MSG_ID_RAW_IMU: raw_imu,
    M.MAVLINK_MSG_ID_SCALED_IMU2: lambda v: _scaled_imu(v, M.MAVLink_scaled_imu2_message),
    M.MAVLINK_MSG_ID_SCALED_IMU3: lambda v: _scaled_imu(v, M.MAVLink_scaled_imu3_message),
    M.MAVLINK_MSG_ID_SCALED_PRESSURE: scaled_pressure,
    M.MAVLINK_MSG_ID_SCALED_PRESSURE2: scaled_pressure2,
    M.MAVLINK_MSG_ID_RC_CHANNELS: rc_channels,
    M.MAVLINK_MSG_ID_RC_CHANNELS_SCALED: rc_channels_scaled,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: servo_output_raw,
    M.MAVLINK_MSG_ID_SIMSTATE: simstate,
    M.MAVLINK_MSG_ID_VIBRATION: vibration,
    M.MAVLINK_MSG_ID_TIMESYNC: timesync,
}
