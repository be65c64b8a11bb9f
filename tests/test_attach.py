"""``rover-iba-sitl --attach`` without a process: the sans-IO Attachment fed the messages a SITL sends."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import math
import socket
from pathlib import Path

import pytest

from rover_iba.config import RoverConfig
from rover_iba.mavlink.dialect import UINT16_MAX, MAVMessage, mavlink
from rover_iba.mavlink.geodesy import latlon_from_ned
from rover_iba.world import World, load_world
from sitl.attach import COMPONENT, TRAJECTORY_COLUMNS, Attachment, AttachStats, PoseSource, run_attached, sitl_home
from sitl.autopilot import sensor_kind
from sitl.ports import free_udp_port
from sitl.sensor_faults import SensorFault, SensorFaults
from tests.conftest import WORLDS

M = mavlink


def _from(msg: MAVMessage, system: int = 1, component: int = 1) -> MAVMessage:
    msg.pack(M.MAVLink(None, srcSystem=system, srcComponent=component))
    return M.MAVLink(None).decode(bytearray(msg.get_msgbuf()))


class FakeSitl:
    """The messages a SITL sends: time, SIMSTATE (or only the estimate) at the pose given."""

    def __init__(self, world: World, simstate: bool = True) -> None:
        self.lat0, self.lon0, _, _ = sitl_home(world)
        self.world = world
        self.simstate = simstate
        self.t_ms = 1000

    def at(self, north_m: float, east_m: float, yaw_rad: float, dt_ms: int = 40) -> list[MAVMessage]:
        """Messages for one instant, the vehicle ``north_m, east_m`` from its start."""
        self.t_ms += dt_ms
        lat, lon = latlon_from_ned(self.lat0, self.lon0, north_m, east_m)
        out = [_from(M.MAVLink_system_time_message(0, self.t_ms)),
               _from(M.MAVLink_attitude_message(self.t_ms, 0, 0, yaw_rad, 0, 0, 0))]
        if self.simstate:
            out.append(_from(M.MAVLink_simstate_message(0, 0, yaw_rad, 0, 0, 0, 0, 0, 0, round(lat * 1e7),
                                                        round(lon * 1e7))))
        out.append(_from(M.MAVLink_global_position_int_message(self.t_ms, round(lat * 1e7), round(lon * 1e7),
                                                               0, 0, 0, 0, 0, 0)))
        return out


def _attached(world: World, config: RoverConfig, faults: SensorFaults | None = None) -> Attachment:
    att = Attachment(world, config, sensor_kind(config), faults, range_rate_hz=10.0)
    att.handle(_from(M.MAVLink_heartbeat_message(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0, 3)))
    return att


def _feed(att: Attachment, msgs: list[MAVMessage]) -> list[MAVMessage]:
    for m in msgs:
        att.handle(m)
    return att.due()


def test_a_lidar_layout_sends_obstacle_distance_of_the_world_from_the_true_pose(lidar_config: RoverConfig) -> None:
    world = load_world(WORLDS / "single-block.toml")   # block face at x = 10 m
    att = _attached(world, lidar_config)
    sitl = FakeSitl(world)
    _feed(att, sitl.at(0.0, 0.0, 0.0))     # the first pose anchors the world's start
    sent = _feed(att, sitl.at(4.0, 0.0, 0.0, dt_ms=200))
    assert [m.get_type() for m in sent] == ["OBSTACLE_DISTANCE"]
    od = sent[0]
    assert od.frame == M.MAV_FRAME_BODY_FRD and od.increment_f == pytest.approx(5.0)
    assert od.distances[0] == pytest.approx(600, abs=2)          # 10 - 4 m ahead, in cm
    behind = od.distances[36]
    assert behind == od.max_distance + 1 or behind > 700           # nothing near behind
    assert att.source is PoseSource.SIMSTATE


def test_the_heading_turns_the_picture(lidar_config: RoverConfig) -> None:
    world = load_world(WORLDS / "single-block.toml")
    att = _attached(world, lidar_config)
    sitl = FakeSitl(world)
    _feed(att, sitl.at(0.0, 0.0, 0.0))
    od = _feed(att, sitl.at(4.0, 0.0, math.pi / 2, dt_ms=200))[0]   # facing east: the block is on the left
    assert od.distances[54] == pytest.approx(600, abs=2)            # 270 deg clockwise = left
    assert od.distances[0] > 700


def test_a_proximity_layout_sends_one_distance_sensor_per_sector(ardupilot8_config: RoverConfig) -> None:
    world = load_world(WORLDS / "single-block.toml")
    att = _attached(world, ardupilot8_config)
    sitl = FakeSitl(world)
    _feed(att, sitl.at(0.0, 0.0, 0.0))
    sent = _feed(att, sitl.at(4.0, 0.0, 0.0, dt_ms=200))
    assert [(m.id, m.orientation) for m in sent] == [(k, k) for k in range(8)]
    assert sent[0].current_distance == pytest.approx(600, abs=2)
    assert all(m.horizontal_fov == pytest.approx(math.radians(45.0)) for m in sent)


def test_ranges_follow_the_sitls_clock_not_the_message_count(lidar_config: RoverConfig) -> None:
    world = load_world(WORLDS / "single-block.toml")
    att = _attached(world, lidar_config)
    sitl = FakeSitl(world)
    sent = sum(len(_feed(att, sitl.at(0.0, 0.0, 0.0, dt_ms=20))) for _ in range(100))   # 2 s of SITL time
    assert 19 <= sent <= 21                                                         # at 10 Hz


def test_a_body_inside_an_obstacle_is_a_collision_counted_once_per_contact(lidar_config: RoverConfig) -> None:
    world = load_world(WORLDS / "single-block.toml")
    att = _attached(world, lidar_config)
    sitl = FakeSitl(world)
    for north in (0.0, 5.0, 9.5, 9.8, 10.5, 9.0, 9.9):
        _feed(att, sitl.at(north, 0.0, 0.0))
    rows = att.drain_rows()
    assert [r[5] for r in rows] == [0, 0, 0, 1, 1, 0, 1]   # body radius 0.3: 9.8 m touches the face at 10
    assert att.stats.collisions == 2
    assert att.stats.min_clearance_m < 0.0
    assert any("collision at N9.8" in e for e in att.drain_events())


def test_without_simstate_it_follows_the_estimate_and_says_so(lidar_config: RoverConfig) -> None:
    world = load_world(WORLDS / "single-block.toml")
    att = _attached(world, lidar_config)
    sitl = FakeSitl(world, simstate=False)
    sitl.t_ms = 42_000             # booted 42 s ago (ArduPilot's SITL takes that long): SIMSTATE still gets its wait
    att.requests()
    sent = []
    for _ in range(70):            # 2.8 s of SITL time since it was asked for: still waiting
        sent += _feed(att, sitl.at(4.0, 0.0, 0.0))
    assert att.source is None and not sent
    for _ in range(30):            # past the wait for SIMSTATE
        sent += _feed(att, sitl.at(4.0, 0.0, 0.0))
    assert att.source is PoseSource.ESTIMATE
    assert sent and sent[-1].distances[0] == pytest.approx(1000, abs=2)   # anchored at the first estimate
    assert any("estimate" in e for e in att.drain_events())


def test_only_the_autopilots_own_messages_move_the_world(lidar_config: RoverConfig) -> None:
    world = load_world(WORLDS / "single-block.toml")
    att = _attached(world, lidar_config)
    sitl = FakeSitl(world)
    _feed(att, sitl.at(0.0, 0.0, 0.0))
    lat, lon = latlon_from_ned(sitl.lat0, sitl.lon0, 9.9, 0.0)
    att.handle(_from(M.MAVLink_simstate_message(0, 0, 0, 0, 0, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7)),
                     system=77))
    assert att.pose is not None and att.pose.x_m == pytest.approx(0.0, abs=0.02)


def test_a_start_off_the_origin_keeps_world_coordinates(lidar_config: RoverConfig) -> None:
    world = load_world(WORLDS / "rooms.toml")    # starts at (3, 20)
    att = _attached(world, lidar_config)
    sitl = FakeSitl(world)
    _feed(att, sitl.at(0.0, 0.0, 0.0))
    _feed(att, sitl.at(1.0, 2.0, 0.0))
    assert att.pose is not None
    assert (att.pose.x_m, att.pose.y_m) == (pytest.approx(world.start.x_m + 1.0, abs=0.02),
                                           pytest.approx(world.start.y_m + 2.0, abs=0.02))
    assert att.stats.anchor_offset_m < 0.05


def test_interval_requests_repeat_until_accepted(lidar_config: RoverConfig) -> None:
    world = load_world(WORLDS / "single-block.toml")
    att = _attached(world, lidar_config)
    first = att.requests()
    assert {int(m.param1) for m in first} == {M.MAVLINK_MSG_ID_SIMSTATE, M.MAVLINK_MSG_ID_SYSTEM_TIME,
                                               M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}
    assert all(m.param2 >= 25_000 for m in first)     # ArduPilot refuses faster than its 50 Hz loop allows
    assert att.requests() == []                       # not again at once
    sitl = FakeSitl(world)
    _feed(att, sitl.at(0.0, 0.0, 0.0, dt_ms=1500))
    assert len(att.requests()) == 4                   # a second later, unanswered: again
    # answers come in the order asked: one ACK answers one request (the oldest), not all four
    att.handle(_from(M.MAVLink_command_ack_message(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED)))
    att.handle(_from(M.MAVLink_command_ack_message(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_DENIED)))
    _feed(att, sitl.at(0.0, 0.0, 0.0, dt_ms=1500))
    again = att.requests()
    assert {int(m.param1) for m in again} == {int(m.param1) for m in first[1:]}
    for _ in again:
        att.handle(_from(M.MAVLink_command_ack_message(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED)))
    _feed(att, sitl.at(0.0, 0.0, 0.0, dt_ms=1500))
    assert att.requests() == []


def test_blanked_sectors_are_not_sent(ardupilot8_config: RoverConfig, lidar_config: RoverConfig) -> None:
    world = load_world(WORLDS / "single-block.toml")
    faults = SensorFaults((SensorFault.parse("dropout:value=1,beams=340-20"),))
    att = _attached(world, ardupilot8_config, faults)
    sitl = FakeSitl(world)
    _feed(att, sitl.at(0.0, 0.0, 0.0))
    sent = _feed(att, sitl.at(4.0, 0.0, 0.0, dt_ms=200))
    assert [m.id for m in sent] == [1, 2, 3, 4, 5, 6, 7]     # a sensor with no return sends nothing
    att = _attached(world, lidar_config, SensorFaults((SensorFault.parse("dropout:value=1,beams=340-20"),)))
    sitl = FakeSitl(world)
    _feed(att, sitl.at(0.0, 0.0, 0.0))
    od = _feed(att, sitl.at(4.0, 0.0, 0.0, dt_ms=200))[0]
    assert od.distances[0] == UINT16_MAX and od.distances[5] != UINT16_MAX   # lidar: "unknown" slots


def test_run_attached_drives_a_udp_sitl_end_to_end_in_one_process(lidar_config: RoverConfig, tmp_path: Path) -> None:
    """The asyncio shell round the Attachment, against a fake SITL on a UDP socket (the genuine
    one's ``udpclient``): it learns the autopilot from its HEARTBEAT, replies to where the SITL
    sends from, feeds ranges from the fed pose, writes the ground truth, and ends at the
    duration asked in the SITL's seconds."""
    world = load_world(WORLDS / "paper.toml")
    port = free_udp_port()
    traj = tmp_path / "truth.csv"
    heard: list[MAVMessage] = []

    async def fake_sitl(sock: socket.socket, stop: asyncio.Event) -> None:
        sitl = FakeSitl(world)
        parser = M.MAVLink(None)
        hb = _from(M.MAVLink_heartbeat_message(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0, 3))
        north = 0.0
        while not stop.is_set():
            north += 0.02
            for m in [hb, *sitl.at(north, 0.0, 0.0, dt_ms=40)]:
                sock.sendto(m.get_msgbuf(), ("127.0.0.1", port))
            with contextlib.suppress(BlockingIOError):
                while True:
                    for m in parser.parse_buffer(sock.recv(65536)) or []:
                        heard.append(m)
                        if m.get_type() == "COMMAND_LONG":
                            ack = _from(M.MAVLink_command_ack_message(m.command, M.MAV_RESULT_ACCEPTED))
                            sock.sendto(ack.get_msgbuf(), ("127.0.0.1", port))
            await asyncio.sleep(0.04)

    async def go() -> AttachStats:
        stop, sitl_done = asyncio.Event(), asyncio.Event()
        att = Attachment(world, lidar_config, sensor_kind(lidar_config), range_rate_hz=10.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
            feeder = asyncio.create_task(fake_sitl(sock, sitl_done))
            try:
                return await asyncio.wait_for(run_attached(att, f"udp:127.0.0.1:{port}", traj, stop, duration_s=2.0),
                                              30.0)
            finally:
                sitl_done.set()
                await feeder

    stats = asyncio.run(go())
    assert stats.sim_s >= 2.0 and stats.pose_source == "simstate"
    kinds = {m.get_type() for m in heard}
    assert {"HEARTBEAT", "OBSTACLE_DISTANCE"} <= kinds, kinds
    ranges = [m for m in heard if m.get_type() == "OBSTACLE_DISTANCE"]
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (1, COMPONENT) for m in ranges)
    # straight behind (beam 36 of 72, 180 degrees) is the arena's south edge, 8 m behind the world's
    # start: the ranges come from the pose fed, which drove about 1 m north
    behind_m = [m.distances[36] / 100.0 for m in ranges]
    assert behind_m[0] == pytest.approx(8.0, abs=0.15) and behind_m[-1] - behind_m[0] > 0.5, behind_m
    rows = list(csv.DictReader(traj.open()))
    assert len(rows) >= 10 and list(rows[0]) == TRAJECTORY_COLUMNS
    xs = [float(r["x_m"]) for r in rows]
    assert xs == sorted(xs) and xs[-1] > xs[0]   # the pose it was fed, moving north
