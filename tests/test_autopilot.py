"""The autopilot interface, both implementations, without a process: detection, modes and their
encoding, readiness, the pilot gate, the setpoint message, the setpoint lifetime, parameters."""

from __future__ import annotations

import math
import struct

import pytest

from rover_iba.autopilot import (
    AUTOPILOT_NAMES,
    ArduPilotRover,
    Autopilot,
    Px4Rover,
    VehicleStatus,
    autopilot_for,
    make_autopilot,
)
from rover_iba.autopilot import px4 as p
from rover_iba.config import AUTOPILOTS
from rover_iba.gates import End, Pass, PilotGate
from rover_iba.mavlink.dialect import TYPE_MASK_VELOCITY, TYPE_MASK_VELOCITY_YAW_RATE, RoverMode
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.types import VelocityCommand
from tests.conftest import CAR_TOML, LIDAR72, ROVER_TOML
from tests.test_gates import tick

BOTH = [ArduPilotRover(), Px4Rover(yaw_gain=5.0)]


def test_the_heartbeat_decides_unless_the_user_names_one_and_a_contradiction_is_refused() -> None:
    assert isinstance(autopilot_for(M.MAV_AUTOPILOT_PX4), Px4Rover)
    assert isinstance(autopilot_for(M.MAV_AUTOPILOT_ARDUPILOTMEGA), ArduPilotRover)
    assert isinstance(autopilot_for(M.MAV_AUTOPILOT_GENERIC), ArduPilotRover)   # as before PX4 support
    assert isinstance(autopilot_for(M.MAV_AUTOPILOT_GENERIC, "px4"), Px4Rover)   # a bridge that does not say
    refused = autopilot_for(M.MAV_AUTOPILOT_ARDUPILOTMEGA, "px4")
    assert isinstance(refused, str) and "--autopilot px4" in refused and "ardupilot" in refused
    assert isinstance(autopilot_for(M.MAV_AUTOPILOT_PX4, "ardupilot"), str)
    assert AUTOPILOTS == AUTOPILOT_NAMES   # config.py keeps its own copy, import-light
    with pytest.raises(ValueError):
        make_autopilot("inav")


def test_px4_modes_pack_main_and_sub_mode_and_are_asked_for_that_way() -> None:
    assert p.OFFBOARD == 0x0006_0000 and p.AUTO_LOITER == 0x0304_0000   # measured HEARTBEAT: 0x3040000
    assert p.main_sub(0x0304_0000) == (4, 3)
    assert p.mode_name(p.POSCTL) == "POSCTL" and p.mode_name(p.AUTO_LOITER) == "AUTO.LOITER"
    assert p.mode_name(p.custom_mode(4, 77)) == "AUTO.77" and p.mode_name(p.custom_mode(42)) == "42.0"
    assert Px4Rover().mode_request(p.AUTO_LOITER).params() == (1, 4, 3)
    assert Px4Rover().mode_request(p.OFFBOARD).params() == (1, 6, 0)
    assert ArduPilotRover().mode_request(RoverMode.GUIDED).params() == (1, 15, 0)
    assert ArduPilotRover().mode_name(RoverMode.HOLD) == "HOLD" and ArduPilotRover().mode_name(99) == "99"
    for ap in BOTH:
        assert ap.mode_name(None) == "unknown"
        assert ap.hold_mode in ap.parked_modes and ap.drive_mode in ap.parked_modes


def test_readiness_reads_each_autopilots_own_report() -> None:
    ardu, px4 = ArduPilotRover(), Px4Rover()
    assert ardu.ready(VehicleStatus(ekf_flags=831)) and not ardu.ready(VehicleStatus(ekf_flags=16 | 1024))
    assert not ardu.ready(VehicleStatus(estimator_flags=1023))       # PX4's message means nothing to it
    assert px4.ready(VehicleStatus(estimator_flags=1023))           # measured on PX4 SIH once the EKF has GPS
    assert not px4.ready(VehicleStatus(estimator_flags=37))         # measured at boot: attitude, no position
    assert not px4.ready(VehicleStatus(estimator_flags=16 | p.ESTIMATOR_GPS_GLITCH))
    assert not px4.ready(VehicleStatus(ekf_flags=831))
    assert ardu.initialising(VehicleStatus(mode=RoverMode.INITIALISING))
    assert not ardu.initialising(VehicleStatus(mode=4))
    assert px4.initialising(VehicleStatus(system_status=M.MAV_STATE_UNINIT))   # PX4's first HEARTBEAT, measured
    assert not px4.initialising(VehicleStatus(system_status=M.MAV_STATE_STANDBY))
    assert Px4Rover.prearm_ok(VehicleStatus(sensors_health=0x1320C83F)) is True   # measured, ready to arm
    assert Px4Rover.prearm_ok(VehicleStatus(sensors_health=0x0320C83F)) is False
    assert Px4Rover.prearm_ok(VehicleStatus()) is None


@pytest.mark.parametrize("ap", BOTH, ids=lambda a: a.name)
def test_the_pilot_gate_ends_the_goal_outside_the_drive_mode_or_disarmed(ap: Autopilot) -> None:
    gate = PilotGate(ap)
    assert isinstance(gate.check(tick(mode=ap.drive_mode, armed=True)), Pass)
    other = ap.hold_mode
    verdict = gate.check(tick(mode=other, armed=True))
    assert isinstance(verdict, End) and verdict.outcome == 5
    assert f"mode {ap.mode_name(other)}" in verdict.message
    disarmed = gate.check(tick(mode=ap.drive_mode, armed=False))
    assert isinstance(disarmed, End) and "disarmed" in disarmed.message


def test_a_px4_pilot_in_posctl_is_named_in_px4s_terms() -> None:
    verdict = PilotGate(Px4Rover()).check(tick(mode=p.POSCTL, armed=True))
    assert isinstance(verdict, End) and "mode POSCTL" in verdict.message
    # and an ArduPilot gate never takes PX4's OFFBOARD number for GUIDED
    assert isinstance(PilotGate().check(tick(mode=p.OFFBOARD, armed=True)), End)


def test_ardupilot_gets_speed_and_turn_rate_as_before() -> None:
    msg = ArduPilotRover().setpoint(VelocityCommand(0.4, -0.3), 1234, 1, 1)
    assert (msg.coordinate_frame, msg.type_mask) == (M.MAV_FRAME_BODY_NED, TYPE_MASK_VELOCITY_YAW_RATE)
    assert (msg.vx, msg.vy, msg.yaw_rate) == pytest.approx((0.4, 0.0, -0.3))
    reverse = ArduPilotRover().setpoint(VelocityCommand(-0.2, 0.0), 0, 1, 1)
    assert reverse.vx == pytest.approx(-0.2)               # Rover reverses on a negative vx
    assert ArduPilotRover().runnable(VelocityCommand(0.0, 0.5)) == VelocityCommand(0.0, 0.5)


@pytest.mark.parametrize("rate", [0.0, 0.3, -0.5, 1.2])
def test_px4_gets_the_speed_along_a_course_that_leads_the_nose_by_rate_over_ro_yaw_p(rate: float) -> None:
    msg = Px4Rover(yaw_gain=5.0).setpoint(VelocityCommand(0.44, rate), 10, 7, 1)
    assert (msg.target_system, msg.coordinate_frame, msg.type_mask) == (7, M.MAV_FRAME_BODY_NED, TYPE_MASK_VELOCITY)
    assert math.hypot(msg.vx, msg.vy) == pytest.approx(0.44, abs=1e-6)   # PX4 takes the norm as the speed
    assert math.atan2(msg.vy, msg.vx) == pytest.approx(rate / 5.0, abs=1e-6)
    assert msg.yaw_rate == 0.0                               # ignored by PX4's rover offboard mode


def test_px4_sends_stops_for_what_its_rover_cannot_run() -> None:
    px4 = Px4Rover(yaw_gain=5.0)
    for cmd in (VelocityCommand(-0.3, 0.0), VelocityCommand(0.0, 0.8), VelocityCommand(math.nan, 0.1),
                VelocityCommand(0.3, math.inf)):
        msg = px4.setpoint(cmd, 0, 1, 1)
        assert (msg.vx, msg.vy) == (0.0, 0.0), cmd
    assert px4.runnable(VelocityCommand(0.0, 0.8, mode="follow_left")) == VelocityCommand(0.0, 0.0, mode="follow_left")
    assert px4.runnable(VelocityCommand(-0.2, 0.0)).speed_mps == 0.0
    assert px4.runnable(VelocityCommand(0.2, 0.4)) == VelocityCommand(0.2, 0.4)
    wide = px4.setpoint(VelocityCommand(0.2, 50.0), 0, 1, 1)
    assert math.atan2(wide.vy, wide.vx) == pytest.approx(math.radians(60.0))   # the lead is bounded


def test_the_setpoint_lifetime_is_each_autopilots_own_timeout() -> None:
    assert ArduPilotRover().setpoint_lifetime_s({}) == 3.0
    assert Px4Rover().setpoint_lifetime_s({"COM_OF_LOSS_T": 1.0}) == pytest.approx(1.0 + p.FAILSAFE_REACTION_S)
    assert Px4Rover().setpoint_lifetime_s({"COM_OF_LOSS_T": 2.5}) == pytest.approx(2.5 + p.FAILSAFE_REACTION_S)
    assert Px4Rover().setpoint_lifetime_s({}) == pytest.approx(p.DEFAULT_OF_LOSS_T_S + p.FAILSAFE_REACTION_S)


def test_px4_integer_parameters_arrive_bytewise_and_are_decoded() -> None:
    px4 = Px4Rover()
    as_float = struct.unpack("<f", struct.pack("<i", 3))[0]      # COM_OBL_RC_ACT = 3, as PX4 sends it
    assert px4.decode_param(as_float, M.MAV_PARAM_TYPE_INT32) == 3.0
    assert px4.decode_param(struct.unpack("<f", struct.pack("<i", -1))[0], M.MAV_PARAM_TYPE_INT32) == -1.0
    assert px4.decode_param(1.5, M.MAV_PARAM_TYPE_REAL32) == 1.5
    assert ArduPilotRover().decode_param(3.0, M.MAV_PARAM_TYPE_INT8) == 3.0   # ArduPilot casts


def test_px4_takes_its_yaw_gain_from_the_vehicle_and_warns_of_a_failsafe_that_drives() -> None:
    px4 = Px4Rover()
    assert px4.configure({"RO_YAW_P": 5.0, "COM_OBL_RC_ACT": 0.0}) == []
    assert px4.yaw_gain == 5.0
    warnings = px4.configure({"RO_YAW_P": 0.0, "COM_OBL_RC_ACT": 3.0})
    assert px4.yaw_gain == 5.0 and len(warnings) == 2
    assert any("Return mode" in w for w in warnings) and any("RO_YAW_P" in w for w in warnings)


def test_only_ardupilot_gets_its_car_steering_correction_on_the_wire() -> None:
    from rover_iba.car_steering import wire_command
    from rover_iba.config import load_rover_config
    car = load_rover_config(CAR_TOML, LIDAR72).vehicle
    skid = load_rover_config(ROVER_TOML, LIDAR72).vehicle
    cmd = VelocityCommand(0.44, 0.3)
    ardupilot, px4 = ArduPilotRover(), Px4Rover()
    assert ardupilot.wire(car, cmd) == wire_command(car, cmd)
    assert ardupilot.wire(car, cmd).yaw_rate_radps != cmd.yaw_rate_radps   # the correction is there
    assert ardupilot.wire(skid, cmd) == cmd
    assert px4.wire(car, cmd) == cmd and px4.wire(skid, cmd) == cmd        # PX4 converts rates itself


def test_a_car_that_can_reverse_is_planned_without_reversing_on_px4_only() -> None:
    from dataclasses import replace

    from rover_iba.config import load_rover_config
    from rover_iba.planners.base import PlannerParams
    config = load_rover_config(CAR_TOML, LIDAR72)
    car = config.vehicle
    assert car.can_reverse and car.max_reverse_speed_mps > 0.0
    on_px4 = Px4Rover().drivable(car)
    assert not on_px4.can_reverse and on_px4.max_reverse_speed_mps == 0.0
    assert on_px4.min_turn_radius_m == car.min_turn_radius_m and on_px4.body == car.body
    assert ArduPilotRover().drivable(car) == car
    assert Px4Rover().drivable(on_px4) == on_px4
    skid = load_rover_config(ROVER_TOML, LIDAR72).vehicle
    skid_that_may_reverse = replace(skid, can_reverse=True, max_reverse_speed_mps=0.3)
    assert Px4Rover().drivable(skid_that_may_reverse) == skid_that_may_reverse   # its planner never reverses
    assert PlannerParams.from_config(on_px4, config.planner).max_reverse_speed_mps == 0.0   # what it plans
    assert PlannerParams.from_config(car, config.planner).max_reverse_speed_mps > 0.0
