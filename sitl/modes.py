"""Rover's modes as the mode checks, arming checks and HEARTBEAT see them.

From ArduPilot 4.7 ``Rover/mode.h`` (``requires_position``, ``requires_velocity``,
``has_manual_input``, ``is_autopilot_mode``, ``allows_arming``; the defaults are true, true,
false, false, true) and ``Rover/GCS_MAVLink_Rover.cpp`` (``base_mode``,
``vehicle_system_status``). Only MANUAL, ACRO, HOLD, LOITER and GUIDED are simulated; the others
are listed so that their checks are ArduPilot's when they are asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

from rover_iba.mavlink.dialect import RoverMode, mavlink


@dataclass(frozen=True)
class ModeInfo:
    requires_position: bool = True
    requires_velocity: bool = True
    manual_input: bool = False
    autopilot: bool = False
    allows_arming: bool = True


MODES: dict[RoverMode, ModeInfo] = {
    RoverMode.MANUAL: ModeInfo(requires_position=False, requires_velocity=False, manual_input=True),
    RoverMode.ACRO: ModeInfo(requires_position=False, manual_input=True),
    RoverMode.STEERING: ModeInfo(requires_position=False, manual_input=True),
    RoverMode.HOLD: ModeInfo(requires_position=False, requires_velocity=False),
    RoverMode.LOITER: ModeInfo(autopilot=True),
    RoverMode.FOLLOW: ModeInfo(autopilot=True),
    RoverMode.SIMPLE: ModeInfo(),
    RoverMode.DOCK: ModeInfo(autopilot=True),
    RoverMode.CIRCLE: ModeInfo(autopilot=True),
    RoverMode.AUTO: ModeInfo(autopilot=True),
    RoverMode.RTL: ModeInfo(autopilot=True, allows_arming=False),
    RoverMode.SMART_RTL: ModeInfo(autopilot=True, allows_arming=False),
    RoverMode.GUIDED: ModeInfo(autopilot=True),
    RoverMode.INITIALISING: ModeInfo(manual_input=True, allows_arming=False),
}
SIMULATED = frozenset({RoverMode.MANUAL, RoverMode.ACRO, RoverMode.HOLD, RoverMode.LOITER, RoverMode.GUIDED})


def base_mode(mode: RoverMode, armed: bool) -> int:
    """HEARTBEAT.base_mode: custom mode, manual input, guided, armed (not while initialising)."""
    info = MODES[mode]
    flags = int(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if info.manual_input:
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if info.autopilot:
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed and mode is not RoverMode.INITIALISING:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def system_status(mode: RoverMode, failsafe: bool) -> int:
    """HEARTBEAT.system_status: CRITICAL in any failsafe, CALIBRATING while initialising,
    STANDBY in HOLD, ACTIVE otherwise (armed or not)."""
    if failsafe:
        return int(mavlink.MAV_STATE_CRITICAL)
    if mode is RoverMode.INITIALISING:
        return int(mavlink.MAV_STATE_CALIBRATING)
    if mode is RoverMode.HOLD:
        return int(mavlink.MAV_STATE_STANDBY)
    return int(mavlink.MAV_STATE_ACTIVE)
