"""PX4 rovers: OFFBOARD, velocity setpoints (speed + course), AUTO.LOITER at the end.

Sources: PX4-Autopilot's ``src/modules/commander/px4_custom_mode.h`` (mode numbers),
``src/modules/mavlink/mavlink_receiver.cpp`` (SET_POSITION_TARGET_LOCAL_NED: a body-frame
velocity is rotated by the vehicle's yaw), ``src/modules/rover_ackermann/AckermannDriveModes/
AckermannOffboardMode`` (OFFBOARD on an Ackermann rover takes a position or a velocity; a
velocity becomes a speed, its norm, and a yaw setpoint, its direction; yaw, yaw rate and
attitude setpoints are not used), the commander's offboard-loss failsafe (``COM_OF_LOSS_T``,
``COM_OBL_RC_ACT``) and what the genuine PX4 v1.16-dev SITL (SIH, ``sihsim_rover_ackermann``)
was measured doing (docs/px4.md).

* ``custom_mode`` packs ``main_mode << 16 | sub_mode << 24``; DO_SET_MODE takes (1, main, sub).
* Readiness: ESTIMATOR_STATUS (230) with ``ESTIMATOR_POS_HORIZ_ABS`` and neither
  ``ESTIMATOR_GPS_GLITCH`` nor ``ESTIMATOR_ACCEL_ERROR``; PX4 sends no EKF_STATUS_REPORT. Its
  pre-arm verdict is SYS_STATUS's ``MAV_SYS_STATUS_PREARM_CHECK`` health bit (logged, not waited
  for: arming says no with its reasons).
* OFFBOARD is accepted only while setpoints stream (above 2 Hz); the service streams stops for
  :data:`PRESTREAM_S` first.
* The setpoint: a (speed, turn rate) command is sent as a body-frame velocity whose direction
  leads the nose by ``turn rate / RO_YAW_P``: the rover's yaw controller turns at ``RO_YAW_P``
  times that lead. A rover cannot reverse or turn on the spot in PX4's OFFBOARD velocity mode
  (the speed is a norm), so those are sent as stops.
* PX4 drops an offboard stream ``COM_OF_LOSS_T`` (1 s by default) after the last setpoint and
  runs ``COM_OBL_RC_ACT`` (Position mode by default: brake and hold).
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Mapping
from dataclasses import replace
from typing import TYPE_CHECKING

from rover_iba.autopilot.base import Autopilot, ModeRequest, VehicleStatus
from rover_iba.mavlink.dialect import TYPE_MASK_VELOCITY, MAVMessage, mavlink
from rover_iba.types import VelocityCommand

if TYPE_CHECKING:
    from rover_iba.config import VehicleLimits

M = mavlink
PRESTREAM_S = 1.0              # setpoints before asking for OFFBOARD (PX4 needs them above 2 Hz)
FAILSAFE_REACTION_S = 0.5      # after COM_OF_LOSS_T, until PX4's failsafe has the rover braking (measured: docs/px4.md)
MAX_LEAD_RAD = math.radians(60.0)
DEFAULT_OF_LOSS_T_S = 1.0      # COM_OF_LOSS_T's default
OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return mode", 4: "Land mode",
               5: "Hold mode", 6: "Terminate", 7: "Disarm"}

# ESTIMATOR_STATUS flags (ESTIMATOR_STATUS_FLAGS in common.xml)
ESTIMATOR_POS_HORIZ_ABS = 16
ESTIMATOR_GPS_GLITCH = 1024
ESTIMATOR_ACCEL_ERROR = 2048
PREARM_CHECK = 0x1000_0000     # MAV_SYS_STATUS_PREARM_CHECK


class MainMode(enum.IntEnum):
    """PX4_CUSTOM_MAIN_MODE (px4_custom_mode.h)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8
    SIMPLE = 9
    TERMINATION = 10


class AutoSubMode(enum.IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO (px4_custom_mode.h)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10


def custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 main and sub mode."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def main_sub(mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a HEARTBEAT.custom_mode."""
    return (mode >> 16) & 0xFF, (mode >> 24) & 0xFF


OFFBOARD = custom_mode(MainMode.OFFBOARD)
POSCTL = custom_mode(MainMode.POSCTL)
MANUAL = custom_mode(MainMode.MANUAL)
AUTO_LOITER = custom_mode(MainMode.AUTO, AutoSubMode.LOITER)
AUTO_MISSION = custom_mode(MainMode.AUTO, AutoSubMode.MISSION)
AUTO_RTL = custom_mode(MainMode.AUTO, AutoSubMode.RTL)


def mode_name(mode: int | None) -> str:
    """PX4's own names (``POSCTL``, ``AUTO.LOITER``, ``OFFBOARD``); ``main.sub`` when unknown."""
    if mode is None:
        return "unknown"
    main, sub = main_sub(mode)
    try:
        name = MainMode(main).name
    except ValueError:
        return f"{main}.{sub}"
    if main == MainMode.AUTO:
        try:
            return f"AUTO.{AutoSubMode(sub).name}"
        except ValueError:
            return f"AUTO.{sub}"
    return name if sub == 0 else f"{name}.{sub}"


def course_lead_rad(yaw_rate_radps: float, yaw_gain: float) -> float:
    """How far ahead of the nose the velocity points so PX4's yaw controller (``RO_YAW_P``)
    turns at ``yaw_rate_radps``; bounded to +-60 degrees."""
    return max(-MAX_LEAD_RAD, min(MAX_LEAD_RAD, yaw_rate_radps / yaw_gain))


def offboard_setpoint_message(command: VelocityCommand, time_boot_ms: int, target_system: int,
                              target_component: int, yaw_gain: float) -> MAVMessage:
    """SET_POSITION_TARGET_LOCAL_NED for PX4's rover OFFBOARD: MAV_FRAME_BODY_NED, velocity only
    (type_mask 3527), speed ``command.speed_mps`` along a course ``course_lead_rad`` off the
    nose. A command the rover cannot run (reverse, a turn on the spot, non-finite) is a stop."""
    speed, rate = command.speed_mps, command.yaw_rate_radps
    vx = vy = 0.0
    if math.isfinite(speed) and math.isfinite(rate) and speed > 0.0:
        lead = course_lead_rad(rate, yaw_gain)
        vx, vy = speed * math.cos(lead), speed * math.sin(lead)
    return M.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, target_system, target_component, M.MAV_FRAME_BODY_NED, TYPE_MASK_VELOCITY,
        0.0, 0.0, 0.0, vx, vy, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class Px4Rover(Autopilot):
    name = "px4"
    label = "PX4"
    mav_autopilot = M.MAV_AUTOPILOT_PX4
    drive_mode = OFFBOARD
    hold_mode = AUTO_LOITER
    parked_modes = frozenset({AUTO_LOITER, OFFBOARD})
    heartbeat_interval_us = None        # PX4 answers SET_MESSAGE_INTERVAL(HEARTBEAT) with FAILED (measured)
    stream_fallback = False             # PX4 has no REQUEST_DATA_STREAM groups
    prestream_s = PRESTREAM_S
    ready_wait = "an absolute position (ESTIMATOR_STATUS)"
    vehicle_params = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "RO_YAW_P")

    def __init__(self, yaw_gain: float = 1.0) -> None:
        self.yaw_gain = yaw_gain        # RO_YAW_P, read from the vehicle by configure()

    def mode_name(self, mode: int | None) -> str:
        return mode_name(mode)

    def mode_request(self, mode: int) -> ModeRequest:
        main, sub = main_sub(mode)
        return ModeRequest(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def initialising(self, status: VehicleStatus) -> bool:
        return status.system_status in (None, M.MAV_STATE_UNINIT, M.MAV_STATE_BOOT)

    def ready(self, status: VehicleStatus) -> bool:
        f = status.estimator_flags
        return (f is not None and bool(f & ESTIMATOR_POS_HORIZ_ABS)
                and not f & (ESTIMATOR_GPS_GLITCH | ESTIMATOR_ACCEL_ERROR))

    @staticmethod
    def prearm_ok(status: VehicleStatus) -> bool | None:
        """PX4's pre-arm verdict from SYS_STATUS (None before the first)."""
        h = status.sensors_health
        return None if h is None else bool(h & PREARM_CHECK)

    def stream_rates(self, rate_hz: float) -> dict[int, float]:
        return {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: rate_hz, M.MAVLINK_MSG_ID_ATTITUDE: rate_hz,
                M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 2.0}

    def setpoint(self, command: VelocityCommand, time_boot_ms: int, target_system: int,
                 target_component: int) -> MAVMessage:
        return offboard_setpoint_message(command, time_boot_ms, target_system, target_component, self.yaw_gain)

    def runnable(self, command: VelocityCommand) -> VelocityCommand:
        if command.speed_mps > 0.0 or (command.speed_mps == 0.0 and command.yaw_rate_radps == 0.0):
            return command
        return VelocityCommand(0.0, 0.0, command.status, command.mode, command.note)

    def drivable(self, vehicle: VehicleLimits) -> VehicleLimits:
        """No reversing: an OFFBOARD velocity is a speed (its norm) and a course, so a car that
        can reverse under a pilot still cannot under the service, and its planner must know."""
        if not (vehicle.is_car and vehicle.can_reverse):   # a skid rover's planner never reverses
            return vehicle
        return replace(vehicle, can_reverse=False, max_reverse_speed_mps=0.0)

    def setpoint_lifetime_s(self, params: Mapping[str, float]) -> float:
        loss_t = params.get("COM_OF_LOSS_T", DEFAULT_OF_LOSS_T_S)
        return max(0.0, loss_t) + FAILSAFE_REACTION_S

    def configure(self, params: Mapping[str, float]) -> list[str]:
        warnings = []
        gain = params.get("RO_YAW_P")
        if gain is not None and math.isfinite(gain) and gain > 0.0:
            self.yaw_gain = gain
        else:
            warnings.append(f"RO_YAW_P is {gain}: the rover's yaw controller is not tuned; turning with a "
                            f"course lead of turn rate / {self.yaw_gain:g}")
        action = params.get("COM_OBL_RC_ACT")
        if action is not None and int(action) in (3, 6):
            warnings.append(f"COM_OBL_RC_ACT is {int(action)} ({OBL_ACTIONS[int(action)]}): if this service stops, "
                            "PX4 will not simply brake (docs/px4.md)")
        return warnings

    def decode_param(self, value: float, param_type: int) -> float:
        """PX4 sends integer parameters bytewise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE):
        the float's four bytes are the integer's."""
        raw = struct.pack("<f", value)
        if param_type == M.MAV_PARAM_TYPE_INT32:
            return float(struct.unpack("<i", raw)[0])
        if param_type == M.MAV_PARAM_TYPE_UINT32:
            return float(struct.unpack("<I", raw)[0])
        sizes = {M.MAV_PARAM_TYPE_INT8: (1, True), M.MAV_PARAM_TYPE_UINT8: (1, False),
                 M.MAV_PARAM_TYPE_INT16: (2, True), M.MAV_PARAM_TYPE_UINT16: (2, False)}
        if param_type in sizes:
            size, signed = sizes[param_type]
            return float(int.from_bytes(raw[:size], "little", signed=signed))
        return value
