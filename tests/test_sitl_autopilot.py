"""The simulated autopilot without any I/O: boot, modes, arming, GUIDED, params, missions, bad input."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rover_iba.config import RoverConfig, load_rover_config
from rover_iba.kinematics import VehicleState
from rover_iba.mavlink import dialect as d
from rover_iba.mavlink.dialect import RoverMode
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.types import Pose2D
from rover_iba.world import load_world
from sitl.autopilot import Autopilot, check_sensor_layout, sensor_kind
from sitl.params import ParamStore
from sitl.server import Server
from sitl.telemetry import unix_usec
from tests.conftest import ARDUPILOT8, ROVER_TOML, WORLDS

LINK = 1


class Harness:
    """An autopilot with one client link; messages go through real MAVLink bytes both ways."""

    def __init__(self, world: str = "empty", config: RoverConfig | None = None,
                 params: ParamStore | None = None, sysid: int = 255) -> None:
        self.ap = Autopilot(load_world(WORLDS / f"{world}.toml"), config or RoverConfig(), params)
        self.ap.link_opened(LINK)
        self.client = FrameCodec(sysid, 190)
        self.ap_codec = FrameCodec(1, 1)
        self.inbox: list[Any] = []

    def send(self, msg: Any) -> list[Any]:
        for m in self.ap_codec.feed(self.client.encode(msg)):
            self.ap.handle(LINK, m)
        return self.drain()

    def drain(self) -> list[Any]:
        out = []
        for dest, msg, comp in self.ap.outbox:
            if dest in (None, LINK):
                out.extend(self.client.feed(FrameCodec(self.ap.system_id, comp).encode(msg)))
        self.ap.outbox.clear()
        self.inbox.extend(out)
        return out

    def run(self, seconds: float, each: Any = None) -> None:
        for _ in range(round(seconds * 50)):
            if each is not None:
                each()
            self.ap.step(0.02)
            for msg in self.ap.stream(LINK):
                self.ap.outbox.append((LINK, msg, 1))
            self.drain()

    def command(self, cmd: int, *p: float) -> int:
        params = list(p) + [0.0] * (7 - len(p))
        replies = self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *params))
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == cmd
        return int(acks[0].result)

    def texts(self) -> list[str]:
        """STATUSTEXTs with MAVLink 2 chunks (same non-zero id) joined."""
        out: list[str] = []
        last_id = 0
        for m in self.inbox:
            if m.get_type() != "STATUSTEXT":
                continue
            if m.id and m.id == last_id:
                out[-1] += m.text
            else:
                out.append(m.text)
            last_id = m.id
        return out

    def ready(self) -> Harness:
        self.run(self.ap.boot.gps_s + 0.1)
        return self

    def velocity(self, vx: float, vy: float, mask: int = d.TYPE_MASK_VELOCITY,
                 frame: int = M.MAV_FRAME_LOCAL_NED, yaw_rate: float = 0.0) -> None:
        self.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, mask, 0, 0, 0, vx, vy, 0, 0, 0, 0, 0, yaw_rate))


def guided_armed(h: Harness) -> Harness:
    h.ready()
    assert h.command(M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED) == M.MAV_RESULT_ACCEPTED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    return h


def test_boot_sequence_like_ardupilot() -> None:
    h = Harness()
    h.run(0.5)
    assert {m.get_type() for m in h.inbox} == {"HEARTBEAT"}   # nothing else before the main loop runs
    beat = h.inbox[0]
    assert (beat.custom_mode, beat.base_mode, beat.system_status) == (RoverMode.INITIALISING, 65,
                                                                     M.MAV_STATE_CALIBRATING)
    assert (beat.type, beat.autopilot) == (M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    # a command before "ArduPilot Ready" waits in the port, as ArduPilot's do, and is answered then
    assert not h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, RoverMode.HOLD,
                                                     0, 0, 0, 0, 0))
    h.run(3.0)  # t = 3.5: ready, no origin
    assert [m.result for m in h.inbox if m.get_type() == "COMMAND_ACK"] == [M.MAV_RESULT_ACCEPTED]
    assert h.ap.mode is RoverMode.HOLD and h.texts() == ["ArduPilot Ready"]
    # disarmed, any mode is accepted whatever the EKF (Rover/mode.cpp): GUIDED without an origin too
    assert h.command(M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED) == M.MAV_RESULT_ACCEPTED
    h.run(3.0)
    assert h.texts()[:4] == ["ArduPilot Ready", "EKF3 IMU0 origin set", "EKF3 IMU0 is using GPS",
                             "AHRS: EKF3 active"]
    assert any(m.get_type() == "HOME_POSITION" for m in h.inbox)
    ekf = [m for m in h.inbox if m.get_type() == "EKF_STATUS_REPORT"]
    assert ekf[0].flags == d.EKF_UNINITIALIZED and ekf[-1].flags & d.EKF_POS_HORIZ_ABS
    beats = [m for m in h.inbox if m.get_type() == "HEARTBEAT"]
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in beats} == {(1, 1)}


def last_heartbeat(h: Harness) -> Any:
    beats = h.ap.build(M.MAVLINK_MSG_ID_HEARTBEAT)
    assert beats is not None
    return beats[0]


def test_arming_before_gps_needs_a_mode_without_position() -> None:
    """AP_Arming_Rover.cpp: with ARMING_NEED_LOC 0 the position checks run only for a mode that
    needs one; armed, GUIDED then refuses (Rover/mode.cpp), and 1 s on the EKF failsafe is set."""
    h = Harness()
    h.run(4.5)  # origin set, EKF not yet using GPS
    assert h.command(M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED) == M.MAV_RESULT_ACCEPTED   # disarmed: fine
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert h.texts()[-1] == "Arm: AHRS: not using configured AHRS type" and not h.ap.armed
    assert h.command(M.MAV_CMD_DO_SET_MODE, 1, RoverMode.HOLD) == M.MAV_RESULT_ACCEPTED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert h.ap.armed and h.texts()[-1] == "Throttle armed"
    assert h.command(M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED) == M.MAV_RESULT_FAILED
    assert h.texts()[-1] == "Flight mode change failed" and h.ap.mode is RoverMode.HOLD
    assert last_heartbeat(h).system_status == M.MAV_STATE_STANDBY
    h.run(1.1)
    assert last_heartbeat(h).system_status == M.MAV_STATE_CRITICAL   # EKF failsafe, silently in HOLD
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    assert h.texts()[-2:] == ["Throttle disarmed", "EKF failsafe cleared"]
    assert last_heartbeat(h).system_status == M.MAV_STATE_STANDBY


def test_a_forced_arm_in_guided_without_position_falls_back_to_hold() -> None:
    h = Harness()
    h.run(4.5)
    assert h.command(M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED) == M.MAV_RESULT_ACCEPTED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, d.FORCE_ARM_MAGIC) == M.MAV_RESULT_ACCEPTED
    assert h.ap.armed and h.ap.mode is RoverMode.GUIDED
    h.run(1.1)   # Rover/ekf_check.cpp: 1 s without a position, and GUIDED needs one: Hold
    assert h.ap.mode is RoverMode.HOLD and "EKF failsafe" in h.texts()
    start = h.ap.pose
    h.run(1.0, lambda: h.velocity(0.4, 0.0))
    assert h.ap.pose == start


def test_arming_before_the_imus_settle_and_with_wp_speed_zero_fails() -> None:
    h = Harness()
    h.run(2.5)   # ready, nothing settled yet
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert h.texts()[-1] == "Arm: Gyros inconsistent"
    h.ready()
    assert h.ap.params.set("WP_SPEED", 0.0)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert h.texts()[-1] == "Arm: WP_SPEED too low"


def test_arming_check_zero_skips_checks() -> None:
    h = Harness()
    assert h.ap.params.set("ARMING_CHECK", 0)
    h.run(2.5)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert h.texts()[-2:] == ["Warning: Arming Checks Disabled", "Throttle armed"]


@pytest.mark.parametrize(("base", "mode", "result"), [
    (1, RoverMode.HOLD, M.MAV_RESULT_ACCEPTED),
    (1, RoverMode.MANUAL, M.MAV_RESULT_ACCEPTED),
    (1, 2, M.MAV_RESULT_FAILED),            # no such Rover mode
    (1, 99, M.MAV_RESULT_FAILED),
    (1, RoverMode.AUTO, M.MAV_RESULT_FAILED),  # a real mode this SITL does not simulate
    (0, RoverMode.HOLD, M.MAV_RESULT_DENIED),  # custom mode flag missing
    (1, math.nan, M.MAV_RESULT_DENIED),
    (1, 4.5, M.MAV_RESULT_DENIED),
])
def test_mode_changes(base: int, mode: float, result: int) -> None:
    h = Harness().ready()
    before = h.ap.mode
    assert h.command(M.MAV_CMD_DO_SET_MODE, base, mode) == result
    assert (h.ap.mode == mode) if result == M.MAV_RESULT_ACCEPTED else (h.ap.mode == before)


def test_set_mode_message_changes_the_mode_without_an_ack() -> None:
    """GCS_Common.cpp handle_set_mode (since February 2024): no COMMAND_ACK; the mode change
    sends a HEARTBEAT at once, as every mode change does (Rover::set_mode)."""
    h = Harness().ready()
    replies = h.send(M.MAVLink_set_mode_message(1, 1, RoverMode.GUIDED))
    assert not [m for m in replies if m.get_type() == "COMMAND_ACK"]
    assert [(m.custom_mode, m.base_mode) for m in replies if m.get_type() == "HEARTBEAT"] == [(RoverMode.GUIDED, 9)]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 65535), st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32),
                                       min_size=7, max_size=7))
def test_every_command_gets_exactly_one_ack_and_nothing_moves(cmd: int, p: list[float]) -> None:
    h = Harness()
    h.run(2.1)  # ready: commands are read from the main loop on
    h.command(cmd, *p)  # asserts exactly one COMMAND_ACK with the right command id
    h.run(0.2)
    assert h.ap.state.speed_mps == 0.0


def test_unsupported_command_result() -> None:
    h = Harness().ready()
    assert h.command(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_UNSUPPORTED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 7) == M.MAV_RESULT_UNSUPPORTED


def test_commands_for_other_systems_are_left_alone() -> None:
    h = Harness().ready()
    replies = h.send(M.MAVLink_command_long_message(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert not replies and not h.ap.armed
    assert h.ap.counters.ignored_not_for_us == 1


def test_sysid_enforce_drops_strangers() -> None:
    h = Harness(sysid=42).ready()
    h.ap.params.set("MAV_OPTIONS", 1)   # bit 0: SYSID_ENFORCE before 4.7
    replies = h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert not replies and not h.ap.armed and h.ap.counters.ignored_sysid == 1


def drive(h: Harness, seconds: float, vx: float, vy: float, **kw: Any) -> list[tuple[float, float, float]]:
    track: list[tuple[float, float, float]] = []

    def each() -> None:
        h.velocity(vx, vy, **kw)
        track.append((h.ap.t_s, h.ap.pose.x_m, h.ap.pose.y_m))
    h.run(seconds, each)
    return track


def test_guided_velocity_turns_and_drives_along_the_vector() -> None:
    h = guided_armed(Harness())
    drive(h, 10.0, 0.0, 0.4)  # east
    assert h.ap.pose.y_m > 2.5 and abs(h.ap.pose.x_m) < 0.6
    assert h.ap.pose.yaw_rad == pytest.approx(math.pi / 2, abs=0.05)


def test_speed_is_capped_by_wp_speed_alone() -> None:
    h = guided_armed(Harness())
    assert h.ap.params["WP_SPEED"] == 2.0 and h.ap.params.spec("CRUISE_SPEED") is None
    h.ap.params.set("WP_SPEED", 0.2)
    drive(h, 6.0, 1.0, 0.0)
    assert h.ap.state.speed_mps == pytest.approx(0.2, abs=1e-6)


def test_turn_rate_and_reverse() -> None:
    h = guided_armed(Harness())
    drive(h, 4.0, -0.3, 0.0, mask=d.TYPE_MASK_VELOCITY_YAW_RATE, frame=M.MAV_FRAME_BODY_NED)
    assert h.ap.pose.x_m < -0.8  # reversed
    yaw0 = h.ap.pose.yaw_rad
    drive(h, 1.0, 0.2, 0.0, mask=d.TYPE_MASK_VELOCITY_YAW_RATE, frame=M.MAV_FRAME_BODY_NED, yaw_rate=0.5)
    assert h.ap.pose.yaw_rad - yaw0 == pytest.approx(0.5, abs=0.05)  # clockwise


def test_position_target_reached_within_wp_radius() -> None:
    h = guided_armed(Harness())
    h.ap.params.set("WP_RADIUS", 0.5)
    h.send(M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, d.TYPE_MASK_POSITION,
                                                           5.0, 3.0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    h.run(30.0)  # no stream needed: position targets do not time out
    assert math.hypot(h.ap.pose.x_m - 5.0, h.ap.pose.y_m - 3.0) <= 0.6
    assert h.ap.state.speed_mps == pytest.approx(0.0, abs=0.05)
    assert [m.seq for m in h.inbox if m.get_type() == "MISSION_ITEM_REACHED"] == [0]   # Rover/mode_guided.cpp


@pytest.mark.parametrize("idle_s", [0.0, 31.0])
def test_guided_target_dropped_after_a_fixed_3_s(idle_s: float) -> None:
    """Rover/mode_guided.cpp: more than 3000 ms without a target, "target not received last
    3secs, stopping". Rover has no GUID_TIMEOUT: setting it changes nothing and gets no reply.
    The same at any time of the run (31 s in, a float comparison of summed 0.02 s steps fired
    after exactly 3.00 s)."""
    h = guided_armed(Harness())
    h.run(idle_s)
    assert not h.send(M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 1.0, M.MAV_PARAM_TYPE_REAL32))
    drive(h, 3.0, 0.4, 0.0)
    last = h.ap.target_t_s  # when the last setpoint arrived
    assert h.ap.state.speed_mps > 0.3
    stopped_at = at_rest = None
    for _ in range(250):
        h.run(0.02)
        if stopped_at is None and "target not received last 3secs, stopping" in h.texts():
            stopped_at = h.ap.t_s
        if at_rest is None and h.ap.state.speed_mps == 0.0:
            at_rest = h.ap.t_s
    # the first 20 ms step past 3000 ms: 3.02 s (not a float's 3.0000001 at one time, 2.9999999 at another)
    assert stopped_at is not None and 3.01 < stopped_at - last <= 3.05, stopped_at - last
    assert at_rest is not None and stopped_at <= at_rest <= stopped_at + 0.4 + 0.03   # braking at 1 m/s^2


def test_setpoints_ignored_outside_guided() -> None:
    h = Harness().ready()
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    start = h.ap.pose
    drive(h, 2.0, 0.4, 0.0)  # in MANUAL
    assert h.ap.pose == start and h.ap.counters.setpoints_ignored == 100


def test_mode_change_drops_the_target() -> None:
    h = guided_armed(Harness())
    drive(h, 2.0, 0.4, 0.0)
    h.command(M.MAV_CMD_DO_SET_MODE, 1, RoverMode.HOLD)
    h.run(2.0)
    assert h.ap.state.speed_mps == 0.0 and h.ap.target is None


def test_collision_stops_and_never_penetrates() -> None:
    h = guided_armed(Harness("single-block"))
    clearance: list[float] = []
    radius = h.ap.config.vehicle.radius_m

    def each() -> None:
        h.velocity(0.44, 0.0)
        clearance.append(h.ap.solids.clearance(h.ap.pose.x_m, h.ap.pose.y_m))
    h.run(80.0, each)
    assert h.ap.counters.collisions >= 1
    assert any(t.startswith("SIM: collision") for t in h.texts())
    assert min(clearance) >= radius - 1e-9
    # backing away works after a contact
    x = h.ap.pose.x_m
    drive(h, 2.0, -0.3, 0.0, mask=d.TYPE_MASK_VELOCITY_YAW_RATE, frame=M.MAV_FRAME_BODY_NED)
    assert h.ap.pose.x_m < x - 0.3


def test_ack_ignored_accel_mask_says_so() -> None:
    h = guided_armed(Harness())
    h.velocity(0.4, 0.0, mask=0)
    assert "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask" in h.texts()


def test_streams_follow_set_message_interval_and_request_data_stream() -> None:
    h = Harness().ready()
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000) == 0
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE, 50_000) == \
        M.MAV_RESULT_DENIED  # ArduPilot only receives it
    h.inbox.clear()
    h.run(2.0)
    count = {k: sum(1 for m in h.inbox if m.get_type() == k) for k in ("LOCAL_POSITION_NED", "ATTITUDE", "SYS_STATUS")}
    assert count == {"LOCAL_POSITION_NED": 40, "ATTITUDE": 0, "SYS_STATUS": 2}
    h.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 4, 1))
    h.inbox.clear()
    h.run(2.0)
    assert sum(1 for m in h.inbox if m.get_type() == "ATTITUDE") == 8
    replies = h.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                                    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0, 0, 0, 0, 0, 0))
    assert [m.interval_us for m in replies if m.get_type() == "MESSAGE_INTERVAL"] == [50_000]


def test_request_message_answers_once() -> None:
    h = Harness().ready()
    h.inbox.clear()
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    (ver,) = [m for m in h.inbox if m.get_type() == "AUTOPILOT_VERSION"]
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and ver.flight_sw_version >> 24 == 4
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_DENIED


def test_proximity_layout_is_reported_as_ardupilot_sectors() -> None:
    config = load_rover_config(ROVER_TOML, ARDUPILOT8)
    assert sensor_kind(config) == "proximity"
    h = Harness("single-block", config).ready()
    h.ap.state = VehicleState(Pose2D(5.0, 0.0, 0.0))  # the block's face 5 m ahead
    h.ap.step(0.02)
    msgs = h.ap.build(M.MAVLINK_MSG_ID_DISTANCE_SENSOR)
    assert msgs is not None
    assert sorted(m.id for m in msgs) == [10, 11, 12, 13, 14, 15, 16, 17, 19]
    front = next(m for m in msgs if m.id == 10)
    assert front.orientation == 0 and front.max_distance == 800 and front.current_distance == 500
    assert next(m for m in msgs if m.id == 14).current_distance == 800  # nothing behind within 8 m


def test_lidar_layout_sends_obstacle_distance_from_a_bridge() -> None:
    h = Harness("single-block").ready()
    assert h.ap.sensor_kind == "lidar"
    h.ap.outbox.clear()
    for _ in range(10):
        h.ap.step(0.02)
    bridge = [(m, comp) for _, m, comp in h.ap.outbox if m.get_type() == "OBSTACLE_DISTANCE"]
    assert bridge and {comp for _, comp in bridge} == {M.MAV_COMP_ID_PERIPHERAL}
    msgs = h.ap.build(M.MAVLINK_MSG_ID_DISTANCE_SENSOR)   # the proximity library's faces, from the bridge
    # a face with no valid slot (nothing within range: max + 1) has no distance, and one that has
    # never had one is not sent at all (AP_Proximity_MAV.cpp, GCS_Common.cpp send_proximity)
    assert msgs is not None and 10 in {m.id for m in msgs} and {m.id for m in msgs} < set(range(10, 18))
    assert {m.horizontal_fov for m in msgs} == {0.0} and {m.max_distance for m in msgs} == {1200}


def test_proximity_from_a_companion_with_prx1_type_2() -> None:
    """AP_Proximity_MAV: a sweep's readings share a time_boot_ms and are applied when the next
    sweep starts; a face without a reading for 1 s goes out at max_distance, and when nothing
    has come for 0.5 s nothing goes out at all (sitl/proximity.py)."""
    params = ParamStore()
    params.override("PRX1_TYPE", 2)
    h = Harness(params=params).ready()
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert h.texts()[-1] == "Arm: PRX1: No Data"
    sectors = set(range(8))

    def sweep() -> None:
        if round(h.ap.t_s * 50) % 5 == 0:   # 10 Hz
            for s in sorted(sectors):
                h.send(M.MAVLink_distance_sensor_message(h.ap.time_boot_ms, 20, 1000, 300 + 10 * s, 0, s, s, 0))
    h.run(1.0, sweep)
    msgs = h.ap.build(M.MAVLINK_MSG_ID_DISTANCE_SENSOR)
    # centimetres go through float32 metres and are truncated back: 20 -> 19, 320 -> 319, 370 -> 369
    assert msgs is not None and [(m.id, m.current_distance, m.min_distance) for m in msgs] == [
        (10, 300, 19), (11, 310, 19), (12, 319, 19), (13, 330, 19), (14, 340, 19), (15, 350, 19), (16, 360, 19),
        (17, 369, 19)]
    sectors.discard(3)

    def sector13() -> int | None:   # as this link is sent it (it has seen id 13 valid before)
        return next((m.current_distance for m in h.ap.distance_sensors(h.ap.links[LINK]) if m.id == 13), None)
    h.run(0.9, sweep)
    assert sector13() == 330
    h.run(1.2, sweep)
    assert sector13() == 1000      # no data for over 1 s: max_distance, as if nothing were there
    assert h.ap.build(M.MAVLINK_MSG_ID_DISTANCE_SENSOR) is not None
    assert 13 not in {m.id for m in h.ap.build(M.MAVLINK_MSG_ID_DISTANCE_SENSOR) or []}   # a new channel: never valid
    sectors.clear()
    h.run(0.6, sweep)
    assert h.ap.build(M.MAVLINK_MSG_ID_DISTANCE_SENSOR) == []


def test_bad_layout_refused() -> None:
    from dataclasses import replace

    from rover_iba.config import ring_layout
    with pytest.raises(Exception, match="evenly spaced ring"):
        check_sensor_layout(replace(RoverConfig(), sensors=ring_layout("x", 90, 4.0, 0.2, 10.0)))


def set_param(h: Harness, name: str, value: float) -> list[Any]:
    return [m for m in h.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))
            if m.get_type() == "PARAM_VALUE"]


def test_params_read_set_and_persist_as_ardupilot_does(tmp_path: Path) -> None:
    """GCS_Param.cpp / AP_Param.cpp: ranges are not enforced, an unknown name or a non-finite
    value gets no reply, integers are truncated (+0.01) and clamped to their C type."""
    store = tmp_path / "eeprom.json"
    h = Harness(params=ParamStore(store)).ready()
    replies = h.send(M.MAVLink_param_request_list_message(1, 1))
    values = {m.param_id: m for m in replies if m.get_type() == "PARAM_VALUE"}
    assert "GUID_TIMEOUT" not in values and "SYSID_THISMAV" not in values and values["MAV_SYSID"].param_value == 1
    assert values["MAV_SYSID"].param_type == M.MAV_PARAM_TYPE_INT16
    assert values["WP_RADIUS"].param_type == M.MAV_PARAM_TYPE_REAL32
    assert {m.param_count for m in values.values()} == {len(values)}
    assert {m.param_index for m in values.values()} == set(range(len(values)))
    assert [v.param_value for v in set_param(h, "WP_RADIUS", 1.5)] == [1.5]
    assert [v.param_value for v in set_param(h, "FS_TIMEOUT", 0.5)] == [0.5]          # documented range 1..100
    assert [v.param_value for v in set_param(h, "WP_RADIUS", 500.0)] == [500.0]        # documented range 0..100
    for bad in (math.nan, math.inf, -math.inf):
        assert set_param(h, "WP_RADIUS", bad) == []
    assert h.ap.params["WP_RADIUS"] == 500.0
    assert set_param(h, "NO_SUCH_PARAM", 1.0) == [] and set_param(h, "GUID_TIMEOUT", 1.0) == []
    assert [v.param_value for v in set_param(h, "INITIAL_MODE", 4.5)] == [4.0]       # int8: truncated ...
    assert [v.param_value for v in set_param(h, "INITIAL_MODE", 3.995)] == [4.0]     # ... after adding 0.01
    assert [v.param_value for v in set_param(h, "INITIAL_MODE", 300.0)] == [127.0]   # int8: clamped
    (r,) = h.send(M.MAVLink_param_request_read_message(1, 1, b"WP_SPEED", -1))
    assert r.param_id == "WP_SPEED"
    (r,) = h.send(M.MAVLink_param_request_read_message(1, 1, b"", 0))
    assert r.param_index == 0
    assert not h.send(M.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", -1))
    set_param(h, "MAV_SYSID", 7)
    assert h.ap.system_id == 1  # applies after a reboot
    again = Harness(params=ParamStore(store))
    assert again.ap.params["WP_RADIUS"] == 500.0 and again.ap.system_id == 7


def test_reboot_applies_sysid_and_refuses_when_armed() -> None:
    h = Harness().ready()
    h.ap.params.set("MAV_SYSID", 9)
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert h.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_FAILED
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert h.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_ACCEPTED
    assert h.ap.reboot_pending
    h.ap.reboot()
    assert h.ap.system_id == 9 and h.ap.mode is RoverMode.INITIALISING and h.ap.t_s == 0.0


def _waypoints(n: int) -> list[Any]:
    return [M.MAVLink_mission_item_int_message(1, 1, i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                                               0, 1, 0.0, 0.0, 0.0, math.nan, -353632610 + 100 * i,
                                               1491652300 + 50 * i, 0.0) for i in range(n)]


def upload(h: Harness, items: list[Any]) -> Any:
    replies = h.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    while True:
        (reply,) = replies
        if reply.get_type() == "MISSION_ACK":
            return reply
        assert reply.get_type() == "MISSION_REQUEST_INT"
        replies = h.send(items[reply.seq])


def download(h: Harness) -> list[Any]:
    (count,) = h.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    items = []
    for i in range(count.count):
        (item,) = h.send(M.MAVLink_mission_request_int_message(1, 1, i, 0))
        items.append(item)
    return items


def test_mission_round_trip_and_persistence(tmp_path: Path) -> None:
    store = tmp_path / "eeprom.json"
    h = Harness(params=ParamStore(store)).ready()
    sent = _waypoints(5)
    assert upload(h, sent).type == M.MAV_MISSION_ACCEPTED
    got = download(h)
    fields = ("seq", "frame", "command", "x", "y", "z", "param1", "autocontinue")
    assert [[getattr(m, f) for f in fields] for m in got] == [[getattr(m, f) for f in fields] for m in sent]
    assert all(math.isnan(m.param4) for m in got)
    later = Harness(params=ParamStore(store))
    later.run(2.1)   # read once ready
    assert [(m.x, m.y) for m in download(later)] == [(m.x, m.y) for m in sent]
    (ack,) = h.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    assert ack.type == M.MAV_MISSION_ACCEPTED and len(download(h)) == 1  # home stays


def test_mission_upload_retries_then_cancels() -> None:
    h = Harness().ready()
    h.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    h.run(1.5)
    assert [m.seq for m in h.inbox if m.get_type() == "MISSION_REQUEST_INT"] == [0, 0]
    h.run(6.0)
    acks = [m for m in h.inbox if m.get_type() == "MISSION_ACK"]
    assert acks and acks[-1].type == M.MAV_MISSION_OPERATION_CANCELLED


def test_mission_bad_items_refused() -> None:
    h = Harness().ready()
    h.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
    bad = M.MAVLink_mission_item_int_message(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, 1, 1, math.inf)
    (ack,) = h.send(bad)
    assert ack.type == M.MAV_MISSION_INVALID_PARAM7
    for x, y, result in ((1e30, 1.0, M.MAV_MISSION_INVALID), (95.0, 1.0, M.MAV_MISSION_INVALID_PARAM5_X),
                         (1.0, 200.0, M.MAV_MISSION_INVALID_PARAM6_Y)):
        h.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
        (ack,) = h.send(M.MAVLink_mission_item_message(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, x, y, 0.0))
        assert ack.type == result, (x, y)
    assert len(download(h)) == 1  # nothing of that was stored
    (ack,) = h.send(M.MAVLink_mission_count_message(1, 1, 2, M.MAV_MISSION_TYPE_FENCE))
    assert ack.type == M.MAV_MISSION_UNSUPPORTED
    (count,) = h.send(M.MAVLink_mission_request_list_message(1, 1, M.MAV_MISSION_TYPE_RALLY))
    assert count.count == 0
    (ack,) = h.send(M.MAVLink_mission_request_int_message(1, 1, 50, 0))
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE


def test_gcs_failsafe_holds_after_fs_gcs_timeout_then_fs_timeout() -> None:
    """Rover.cpp gcs_failsafe_check + failsafe.cpp: MAV_GCS_SYSID silent for FS_GCS_TIMEOUT (5 s),
    then FS_TIMEOUT (1.5 s) more: FS_ACTION (Hold)."""
    h = guided_armed(Harness())
    h.ap.params.set("FS_GCS_ENABLE", 1)
    h.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    heard = h.ap.t_s
    fired: list[float] = []

    def each() -> None:
        h.velocity(0.4, 0.0)
        if not fired and "GCS Failsafe" in h.texts():
            fired.append(h.ap.t_s - heard)
    h.run(7.0, each)
    assert fired and 6.5 < fired[0] <= 6.55 and h.ap.mode is RoverMode.HOLD   # 5 s + 1.5 s, then Hold
    h.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    h.run(0.1)
    assert h.texts()[-1] == "GCS Failsafe Cleared"


def test_gcs_failsafe_never_without_a_gcs_nor_in_hold() -> None:
    h = guided_armed(Harness())
    h.ap.params.set("FS_GCS_ENABLE", 1)
    h.run(10.0)                         # the ground station was never heard: no failsafe
    assert h.ap.mode is RoverMode.GUIDED
    h.command(M.MAV_CMD_DO_SET_MODE, 1, RoverMode.HOLD)
    h.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    h.run(10.0)                         # in HOLD without FS_OPTIONS bit 0: none either
    assert "GCS Failsafe" not in h.texts()
    h.ap.params.set("FS_OPTIONS", 1)
    h.run(0.1)
    assert "GCS Failsafe" in h.texts()


def seed_messages() -> list[Any]:
    return [
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 8, d.TYPE_MASK_VELOCITY_YAW_RATE, 1, 2, 0, 0.4, 0.1,
                                                        0, 0, 0, 0, 0.3, 0.2),
        M.MAVLink_set_position_target_global_int_message(0, 1, 1, 6, d.TYPE_MASK_POSITION, -353632610, 1491652300,
                                                         0, 0.4, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 50000, 0, 0, 0, 0, 0),
        M.MAVLink_command_int_message(1, 1, 0, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 148, 0, 0, 0, 0, 0, 0),
        M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 2.0, M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_param_request_read_message(1, 1, b"WP_SPEED", -1),
        M.MAVLink_mission_count_message(1, 1, 3, 0),
        _waypoints(1)[0],
        M.MAVLink_mission_request_int_message(1, 1, 0, 0),
        M.MAVLink_set_mode_message(1, 1, 15),
        M.MAVLink_request_data_stream_message(1, 1, 0, 10, 1),
        M.MAVLink_timesync_message(0, 123),
        M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
    ]


def mutate(frame: bytes, rng: np.random.Generator) -> bytes:
    """Change payload bytes of a MAVLink 2 frame and fix the CRC, so the frame parses with hostile values."""
    b = bytearray(frame)
    n = b[1]
    for _ in range(int(rng.integers(1, 4))):
        if n:
            b[10 + int(rng.integers(0, n))] = int(rng.integers(0, 256))
    msgid = b[7] | b[8] << 8 | b[9] << 16
    crc = M.x25crc(bytes(b[1:10 + n]))
    crc.accumulate(bytes([M.mavlink_map[msgid].crc_extra]))
    b[10 + n], b[11 + n] = crc.crc & 0xFF, crc.crc >> 8
    return bytes(b)


def test_mutated_frames_never_crash_and_never_move_a_disarmed_rover() -> None:
    rng = np.random.default_rng(11)
    h = Harness().ready()
    h.command(M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED)
    # force-arming is a legitimate command a mutation can produce; keep it disarmed by refusing to arm
    h.ap.params.set("ARMING_CHECK", 1)
    seeds = [h.client.encode(m) for m in seed_messages()]
    start = h.ap.pose
    parsed = 0
    for i in range(5000):
        frame = mutate(seeds[i % len(seeds)], rng)
        for m in h.ap_codec.feed(frame):
            parsed += 1
            h.ap.handle(LINK, m)
        try:
            h.drain()
        except Exception as exc:  # a reply the autopilot built must always be encodable
            raise AssertionError(f"unencodable reply after frame {frame.hex()}") from exc
        if h.ap.armed:
            h.ap.armed = False  # a mutated ARM command got through with valid params: fine, but stay put
        if i % 25 == 0:
            h.ap.step(0.02)
    assert parsed > 4000
    assert h.ap.pose == start


def test_a_corrupt_stored_mission_is_ignored_with_a_warning(tmp_path: Path) -> None:
    store = tmp_path / "eeprom.json"
    store.write_text('{"params": {"WP_RADIUS": 2.5}, "mission": [{"seq": 0}, "junk"]}')
    params = ParamStore(store)
    h = Harness(params=params)
    assert h.ap.mission.items == [] and any("stored mission ignored" in e for e in params.load_errors)
    assert h.ap.params["WP_RADIUS"] == 2.5


def test_get_home_position_and_mavftp_refusal() -> None:
    h = Harness()
    h.run(2.5)
    assert h.command(M.MAV_CMD_GET_HOME_POSITION) == M.MAV_RESULT_FAILED  # no home yet
    h.ready()
    h.inbox.clear()
    assert h.command(M.MAV_CMD_GET_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    assert {"HOME_POSITION", "GPS_GLOBAL_ORIGIN"} <= {m.get_type() for m in h.inbox}
    request = bytearray(251)
    request[0:2] = (7).to_bytes(2, "little")
    request[3] = 4  # OpenFileRO
    (reply,) = h.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(request)))
    p = bytes(reply.payload)
    assert (int.from_bytes(p[0:2], "little"), p[3], p[4], p[5], p[12]) == (8, 129, 1, 4, 10)
    assert (reply.target_system, reply.target_component) == (255, 190)


def test_after_a_reboot_the_server_keeps_its_pace_and_unix_time_runs_on() -> None:
    """A reboot restarts the autopilot's time since boot. The server paced itself by that clock
    against the wall time since the run began, so after a reboot it stepped flat out until it
    had caught up (3 s of boot in 0.05 s of wall time, a helper's measurement), and Unix time
    (SYSTEM_TIME, the tlog's stamps) jumped back by the uptime. A machine slower than asked only
    makes the simulated time smaller, so the bound below holds on a loaded machine too."""
    ap = Autopilot(load_world(WORLDS / "empty.toml"), RoverConfig())
    server = Server(ap, speedup=4.0)
    seen: dict[str, float] = {}

    async def reboot_at_2_s() -> None:
        while server.run_s < 2.0:
            await asyncio.sleep(0.01)
        seen["unix_before_s"], seen["asked_wall_s"] = unix_usec(ap) / 1e6, time.monotonic()
        ap.reboot_pending = True
        while server.sim_before_reboot_s == 0.0:   # until the reboot has happened (the next flush)
            await asyncio.sleep(0.001)
        seen["wall_s"], seen["boot_s"], seen["unix_after_s"] = time.monotonic(), ap.t_s, unix_usec(ap) / 1e6

    async def main() -> None:
        task = asyncio.create_task(reboot_at_2_s())
        await server.run(duration_s=4.0)
        await task

    asyncio.run(asyncio.wait_for(main(), 60.0))
    wall_s = time.monotonic() - seen["wall_s"]
    since_reboot_s = ap.t_s - seen["boot_s"]
    # the autopilot's clock when the reboot was seen: no more than the pace allows since it was asked
    assert seen["boot_s"] <= 4.0 * (seen["wall_s"] - seen["asked_wall_s"]) + 0.1, seen
    assert since_reboot_s > 0.5                                    # it did run on after the reboot
    assert since_reboot_s <= 4.0 * wall_s + 0.1, (since_reboot_s, wall_s)   # never faster than asked
    assert seen["unix_after_s"] >= seen["unix_before_s"]
    assert server.run_s == pytest.approx(4.0, abs=0.05)
