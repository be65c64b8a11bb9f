"""ArduPilot Rover: GUIDED, speed + turn-rate targets, HOLD at the end.

Facts from ArduPilot Rover 4.7's source and the recording of its own SITL
(tests/fixtures/ardupilot-rover-4.7.json; docs/mavlink.md, docs/ardupilot.md):

* modes are Rover's ``custom_mode`` numbers (``Rover/mode.h``), asked for with
  MAV_CMD_DO_SET_MODE (1, mode); INITIALISING (16) until "ArduPilot Ready";
* ready when EKF_STATUS_REPORT has ``EKF_POS_HORIZ_ABS`` and not ``EKF_UNINITIALIZED``;
* the setpoint is SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_BODY_NED, type_mask 1479: speed
  (negative reverses) and turn rate, Rover's ``set_desired_turn_rate_and_speed``;
* a velocity, heading or turn-rate target is dropped 3 s after the last one, a constant in
  ``Rover/mode_guided.cpp`` (no parameter: nothing is read from the vehicle).
"""

from __future__ import annotations

from collections.abc import Mapping

from rover_iba.autopilot.base import Autopilot, ModeRequest, VehicleStatus
from rover_iba.car_steering import wire_command
from rover_iba.config import ARDUPILOT_LIFETIME_S, VehicleLimits
from rover_iba.mavlink import dialect as d
from rover_iba.mavlink.codec import setpoint_message
from rover_iba.mavlink.dialect import MAVMessage, RoverMode, mavlink
from rover_iba.types import VelocityCommand

M = mavlink
GUIDED_TIMEOUT_S = ARDUPILOT_LIFETIME_S   # Rover/mode_guided.cpp: "target not received last 3secs, stopping"


class ArduPilotRover(Autopilot):
    name = "ardupilot"
    label = "ArduPilot Rover"
    mav_autopilot = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    drive_mode = int(RoverMode.GUIDED)
    hold_mode = int(RoverMode.HOLD)
    parked_modes = frozenset({int(RoverMode.HOLD), int(RoverMode.GUIDED)})
    heartbeat_interval_us = 200_000      # 5 Hz: a pilot's mode change seen within 0.2 s
    stream_fallback = True
    prestream_s = 0.0
    ready_wait = "EKF origin and absolute position (EKF_STATUS_REPORT)"
    vehicle_params = ()

    def mode_name(self, mode: int | None) -> str:
        if mode is None:
            return "unknown"
        try:
            return RoverMode(mode).name
        except ValueError:
            return str(mode)

    def mode_request(self, mode: int) -> ModeRequest:
        return ModeRequest(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode))

    def initialising(self, status: VehicleStatus) -> bool:
        return status.mode == RoverMode.INITIALISING

    def ready(self, status: VehicleStatus) -> bool:
        f = status.ekf_flags
        return f is not None and bool(f & d.EKF_POS_HORIZ_ABS) and not f & d.EKF_UNINITIALIZED

    def stream_rates(self, rate_hz: float) -> dict[int, float]:
        return {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: rate_hz, M.MAVLINK_MSG_ID_ATTITUDE: rate_hz,
                M.MAVLINK_MSG_ID_DISTANCE_SENSOR: rate_hz, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 2.0}

    def setpoint(self, command: VelocityCommand, time_boot_ms: int, target_system: int,
                 target_component: int) -> MAVMessage:
        return setpoint_message(command, time_boot_ms, target_system, target_component)

    def wire(self, vehicle: VehicleLimits, command: VelocityCommand) -> VelocityCommand:
        """A car: the turn-rate field ArduPilot's steering needs to make the command's arc."""
        return wire_command(vehicle, command)

    def setpoint_lifetime_s(self, params: Mapping[str, float]) -> float:
        return GUIDED_TIMEOUT_S
