"""Connection strings, the range picture and the vehicle reader, without any network."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
import pytest

from rover_iba.clock import Clock
from rover_iba.config import load_rover_config
from rover_iba.errors import CommandRejectedError, ConfigError, LinkError
from rover_iba.link.endpoint import LinkKind, parse_endpoint
from rover_iba.link.transport import MemoryTransport
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink import dialect as d
from rover_iba.mavlink.codec import distance_sensor_message, obstacle_distance_message
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.range_picture import RangePicture
from rover_iba.types import RangeScan
from tests.conftest import ROVER_TOML


@pytest.mark.parametrize(("text", "kind", "host", "port", "device", "baud"), [
    ("udp:14550", LinkKind.UDP_LISTEN, "127.0.0.1", 14550, "", 0),
    ("udpin:0.0.0.0:14550", LinkKind.UDP_LISTEN, "0.0.0.0", 14550, "", 0),
    ("udp:127.0.0.1:14551", LinkKind.UDP_LISTEN, "127.0.0.1", 14551, "", 0),
    ("udpout:10.0.0.2:14550", LinkKind.UDP_OUT, "10.0.0.2", 14550, "", 0),
    ("udpout:[fd00::2]:14550", LinkKind.UDP_OUT, "fd00::2", 14550, "", 0),
    ("udpout:[::1]:14550", LinkKind.UDP_OUT, "::1", 14550, "", 0),
    ("udpin:[::]:14550", LinkKind.UDP_LISTEN, "::", 14550, "", 0),
    ("tcp:127.0.0.1:5760", LinkKind.TCP, "127.0.0.1", 5760, "", 0),
    ("/dev/serial0:921600", LinkKind.SERIAL, "", 0, "/dev/serial0", 921600),
    ("/dev/ttyACM0,115200", LinkKind.SERIAL, "", 0, "/dev/ttyACM0", 115200),
    ("/dev/ttyUSB0", LinkKind.SERIAL, "", 0, "/dev/ttyUSB0", 57600),
])
def test_connection_strings(text: str, kind: LinkKind, host: str, port: int, device: str, baud: int) -> None:
    e = parse_endpoint(text)
    assert (e.kind, e.host, e.port, e.device, e.baud) == (kind, host, port, device, baud)
    assert parse_endpoint(str(e)) == e   # what the logs call it reads back as the same link


@pytest.mark.parametrize("text", ["udpout:fd00::2", "udpout:fd00::1:2", "udpout:::1:14550", "tcp:fe80::1:5760"])
def test_an_ipv6_host_without_brackets_is_refused_not_guessed(text: str) -> None:
    with pytest.raises(ConfigError, match="brackets"):
        parse_endpoint(text)


def test_an_ipv6_host_without_its_port_is_refused_not_misread() -> None:
    with pytest.raises(ConfigError, match="port is missing"):
        parse_endpoint("udpin:[fe80::1%eth0]")
    assert str(parse_endpoint("udpout:[fe80::2%eth1]:14550")) == "udpout:[fe80::2%eth1]:14550"


@pytest.mark.parametrize("text", ["", "udp:", "udp:99999", "tcp:5760", "udpout:14550", "serial0", "http://x",
                                  "/dev/ttyS0:12"])
def test_bad_connection_strings(text: str) -> None:
    with pytest.raises(ConfigError, match="connect"):
        parse_endpoint(text)


def test_service_config_is_validated(tmp_path: Any) -> None:
    cfg = load_rover_config(ROVER_TOML)
    assert cfg.service.stale_s == 0.5 and cfg.service.connect == "udp:14550"
    bad = tmp_path / "rover.toml"
    bad.write_text(ROVER_TOML.read_text().replace("link_timeout_s = 1.0", "link_timeout_s = nan"))
    (tmp_path / "sensors").mkdir()
    (tmp_path / "sensors" / "lidar72.toml").write_text((ROVER_TOML.parent / "sensors/lidar72.toml").read_text())
    with pytest.raises(ConfigError, match=r"safety\.link_timeout_s"):
        load_rover_config(bad)


def wire(msg: Any, component: int = 1) -> Any:
    (back,) = FrameCodec(1, 1).feed(FrameCodec(1, component).encode(msg))
    return back


def lidar_scan(value: float) -> RangeScan:
    n = 72
    b = [math.remainder(2 * math.pi * i / n, 2 * math.pi) for i in range(n)]
    return RangeScan.from_sequences(b, [math.radians(5)] * n, [value] * n, [0.2] * n, [12.0] * n)


def test_range_picture_merges_sources_keeps_layout_and_ages_out() -> None:
    pic = RangePicture(max_age_s=0.5)
    for k in range(8):
        assert pic.add_distance_sensor(wire(distance_sensor_message(0, 10 + k, k, 3.0, 0.2, 8.0, 0.78)), 1.0)
    assert pic.add_distance_sensor(wire(distance_sensor_message(0, 0, 4, 1.5, 0.2, 6.0, 0.3)), 1.0)  # rear sonar
    snap = pic.snapshot(1.2)
    assert snap is not None and snap.source == "distance_sensor" and len(snap.scan) == 9
    assert pic.add_obstacle_distance(wire(obstacle_distance_message(0, lidar_scan(4.0)), 158), 0.0, 1.3)
    snap = pic.snapshot(1.4)  # the lidar plus the sonar; the 8 sectors derived from the lidar are left out
    assert snap is not None and snap.source == "obstacle_distance" and len(snap.scan) == 73
    assert snap.scan.range_m[-1] == pytest.approx(1.5) and snap.oldest_t_s == 1.0
    # the lidar pauses while a sector keeps reporting: still the lidar's layout (never the 8 sectors
    # again), its slots NaN, the sonar stale too: the service sees a stale source and stops
    assert pic.add_distance_sensor(wire(distance_sensor_message(0, 10, 0, 2.0, 0.2, 8.0, 0.78)), 1.7)
    assert pic.add_distance_sensor(wire(distance_sensor_message(0, 0, 4, 1.4, 0.2, 6.0, 0.3)), 1.7)
    later = pic.snapshot(1.85)
    assert later is not None and later.source == "obstacle_distance" and len(later.scan) == 73
    assert np.isnan(later.scan.range_m[:72]).all() and later.scan.range_m[72] == pytest.approx(1.4)
    assert later.oldest_t_s == 1.3
    assert pic.snapshot(2.25) is None  # nothing younger than 0.5 s
    assert pic.newest_age_s(2.25) == pytest.approx(0.55)


def test_start_up_sources_are_required_and_late_ones_must_earn_their_place() -> None:
    pic = RangePicture(max_age_s=0.5, join_s=1.0)
    pic.add_distance_sensor(wire(distance_sensor_message(0, 9, 0, 0.4, 0.2, 8.0, 0.3), 77), -20.0)  # once, long ago
    for t in (0.0, 0.1, 0.2):
        for k in range(8):
            pic.add_distance_sensor(wire(distance_sensor_message(0, 10 + k, k, 3.0, 0.2, 8.0, 0.78)), t)
    pic.seal(0.2)   # what streams now is required; the frame of 20 s ago is not a source
    # one stray frame from a new (component, id): not in the picture, and it never blocks it
    pic.add_distance_sensor(wire(distance_sensor_message(0, 3, 0, 0.5, 0.2, 8.0, 0.3), 42), 0.25)
    for t in (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9):
        for k in range(8):
            pic.add_distance_sensor(wire(distance_sensor_message(0, 10 + k, k, 3.0, 0.2, 8.0, 0.78)), t)
        snap = pic.snapshot(t + 0.01)
        assert snap is not None and len(snap.scan) == 8 and snap.oldest_t_s == t
    # both the start-up frame of 20 s ago and the stray one are counted as sources that went silent
    assert pic.dropped["range source heard briefly, then silent"] == 2
    assert any("heard briefly" in n for n in pic.take_notes())
    # a steady new sonar joins after a second of readings, and from then on it is required
    for i in range(13):
        t = 1.0 + 0.1 * i
        for k in range(8):
            pic.add_distance_sensor(wire(distance_sensor_message(0, 10 + k, k, 3.0, 0.2, 8.0, 0.78)), t)
        pic.add_distance_sensor(wire(distance_sensor_message(0, 5, 4, 1.0, 0.2, 6.0, 0.3), 42), t)
        snap = pic.snapshot(t + 0.01)
        assert snap is not None and len(snap.scan) == (9 if i >= 10 else 8), i
    assert any("joined" in n for n in pic.take_notes())
    # a required source going silent stops the rover (its age shows), as before
    for k in range(8):
        pic.add_distance_sensor(wire(distance_sensor_message(0, 10 + k, k, 3.0, 0.2, 8.0, 0.78)), 2.5)
    snap = pic.snapshot(2.55)
    assert snap is not None and snap.oldest_t_s == pytest.approx(2.2)


def test_range_picture_counts_what_it_drops() -> None:
    pic = RangePicture()
    assert not pic.add_distance_sensor(M.MAVLink_distance_sensor_message(0, 800, 20, 300, 0, 1, 0, 0), 0.0)
    assert not pic.add_distance_sensor(M.MAVLink_distance_sensor_message(0, 20, 800, 300, 0, 19, 24, 0), 0.0)
    bad = M.MAVLink_obstacle_distance_message(0, 0, [100] * 72, 0, 20, 1200, increment_f=math.nan)
    assert not pic.add_obstacle_distance(bad, 0.0, 0.0)
    assert pic.dropped == {"distance_sensor: bad limits": 1, "obstacle_distance: no increment": 1}
    assert pic.snapshot(0.0) is None


class FakeAutopilot:
    """The other end of a MemoryTransport, speaking as system 1 / component 1."""

    def __init__(self, end: MemoryTransport) -> None:
        self.end = end
        self.codec = FrameCodec(1, 1)
        self.rx = FrameCodec(1, 1)
        self.seen: list[Any] = []

    def send(self, msg: Any, system: int = 1, component: int = 1) -> None:
        codec = FrameCodec(system, component)
        self.end.send(codec.encode(msg))

    async def received(self) -> list[Any]:
        """Everything the vehicle has sent so far."""
        while not self.end._rx.empty():
            self.seen += self.rx.feed(await self.end.recv())
        return self.seen


async def _vehicle() -> tuple[Vehicle, FakeAutopilot]:
    a, b = MemoryTransport.pair()
    v = Vehicle(a, Clock())
    await v.start()
    return v, FakeAutopilot(b)


def test_vehicle_finds_the_autopilot_and_ignores_others() -> None:
    async def go() -> None:
        v, ap = await _vehicle()
        ap.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), 255, 190)
        ap.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), 1, 196)
        await asyncio.sleep(0.01)
        assert v.target is None
        ap.send(M.MAVLink_heartbeat_message(10, 3, 1 | 128, 15, 4, 3))
        assert await v.wait_autopilot(1.0) == (1, 1)
        assert v.mode == d.RoverMode.GUIDED and v.armed
        # another vehicle's pose never becomes ours; NaN pose is dropped
        ap.send(M.MAVLink_local_position_ned_message(0, 5.0, 5.0, 0, 0, 0, 0), 2, 1)
        ap.send(M.MAVLink_local_position_ned_message(0, math.nan, 1.0, 0, 0, 0, 0))
        ap.send(M.MAVLink_attitude_message(0, 0, 0, 0.5, 0, 0, 0))
        await asyncio.sleep(0.01)
        assert v.pose(0.0)[0] is None
        # the ground station (system 255) and the other vehicle: dropped from the first frame
        assert v.dropped["other system"] == 2 and v.dropped["local_position_ned: non-finite"] == 1
        ap.send(M.MAVLink_local_position_ned_message(0, 1.0, 2.0, 0, 0, 0, 0))
        await asyncio.sleep(0.01)
        pose, age = v.pose(v.clock.now())
        assert pose is not None and (pose.x_m, pose.y_m, pose.yaw_rad) == (1.0, 2.0, 0.5) and age < 0.1
        await v.close()
    asyncio.run(go())


def test_a_forged_autopilot_heard_first_never_becomes_the_target() -> None:
    async def go() -> None:
        v, ap = await _vehicle()
        for _ in range(5):   # system 77 claims to be an ArduPilot rover, and talks first
            ap.send(M.MAVLink_heartbeat_message(10, 3, 1 | 128, 15, 4, 3), 77, 1)
            ap.send(M.MAVLink_ekf_status_report_message(0x33F, 0, 0, 0, 0, 0), 77, 1)
        await asyncio.sleep(0.01)
        assert v.target is None and v.dropped["other system"] == 10 and not v.autopilots
        ap.send(M.MAVLink_heartbeat_message(10, 3, 1, 4, 4, 3))
        assert await v.wait_autopilot(1.0) == (1, 1)
        assert v.mode == d.RoverMode.HOLD and v.ekf_flags is None
        await v.close()
    asyncio.run(go())


def test_in_auto_mode_every_autopilot_heard_is_listed() -> None:
    async def go() -> None:
        a, b = MemoryTransport.pair()
        v = Vehicle(a, Clock(), autopilot_system=None)
        await v.start()
        ap = FakeAutopilot(b)
        ap.send(M.MAVLink_heartbeat_message(10, 3, 1, 4, 4, 3), 77, 1)
        ap.send(M.MAVLink_heartbeat_message(10, 3, 1, 4, 4, 3), 1, 1)
        await asyncio.sleep(0.01)
        assert v.target == (77, 1) and set(v.autopilots) == {1, 77}
        await v.close()
    asyncio.run(go())


def test_vehicle_commands_wait_for_their_own_ack() -> None:
    async def go() -> None:
        v, ap = await _vehicle()
        ap.send(M.MAVLink_heartbeat_message(10, 3, 1, 0, 3, 3))
        await v.wait_autopilot(1.0)
        task = asyncio.create_task(v.set_mode(d.RoverMode.GUIDED))
        await asyncio.sleep(0.01)
        sent = [m for m in await ap.received() if m.get_type() == "COMMAND_LONG"]
        assert sent and sent[0].command == M.MAV_CMD_DO_SET_MODE and sent[0].param2 == 15
        assert sent[0].get_srcComponent() == 191
        ap.send(M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, 0, 0, 0, 255, 190))  # a GCS's ACK
        await asyncio.sleep(0.01)
        assert not task.done()
        ap.send(M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_FAILED, 0, 0, 1, 191))
        with pytest.raises(CommandRejectedError):
            await task
        with pytest.raises(LinkError, match="no COMMAND_ACK"):
            await v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=0.02, attempts=2)
        beats = [m for m in await ap.received() if m.get_type() == "HEARTBEAT"]
        assert beats and beats[0].type == M.MAV_TYPE_ONBOARD_CONTROLLER
        await v.close()
    asyncio.run(go())


def test_vehicle_reports_a_closed_link() -> None:
    async def go() -> None:
        v, ap = await _vehicle()
        ap.end.close()
        await asyncio.sleep(0.01)
        assert v.closed
        with pytest.raises(LinkError):
            await v.wait_autopilot(0.05)
        await v.close()
    asyncio.run(go())


def test_proximity_sectors_are_wanted_only_without_a_lidar_or_beside_a_rangefinder() -> None:
    def sectors(pic: RangePicture, t: float) -> None:
        for k in range(8):
            pic.add_distance_sensor(wire(distance_sensor_message(0, 10 + k, k, 3.0, 0.2, 8.0, 0.78)), t)

    only_sectors = RangePicture()
    sectors(only_sectors, 0.0)
    only_sectors.seal(0.1)
    assert only_sectors.needs_distance_sensor()
    with_lidar = RangePicture()
    assert with_lidar.needs_distance_sensor()          # before start-up ends, nothing is known
    sectors(with_lidar, 0.0)
    with_lidar.add_obstacle_distance(wire(obstacle_distance_message(0, lidar_scan(4.0)), 158), 0.0, 0.0)
    with_lidar.seal(0.1)
    assert not with_lidar.needs_distance_sensor()      # the sectors are the lidar's, left out
    with_sonar = RangePicture()
    sectors(with_sonar, 0.0)
    with_sonar.add_obstacle_distance(wire(obstacle_distance_message(0, lidar_scan(4.0)), 158), 0.0, 0.0)
    with_sonar.add_distance_sensor(wire(distance_sensor_message(0, 2, 4, 1.0, 0.2, 6.0, 0.3)), 0.0)
    with_sonar.seal(0.1)
    assert with_sonar.needs_distance_sensor()          # a rangefinder (id 2) comes the same way


def test_the_pose_a_reading_was_taken_at_is_remembered() -> None:
    """The scan topic places a reading with the pose heard when it arrived, not the latest: a
    rover turning at 1 rad/s would otherwise smear a 10 m return by a metre per 0.1 s."""
    a, _ = MemoryTransport.pair()
    v = Vehicle(a, Clock())
    assert v.pose_near(0.0) is None
    for i in range(300):   # 30 s of a rover turning at 1 rad/s, position and attitude at 10 Hz
        t = 0.1 * i
        v._on_local(M.MAVLink_local_position_ned_message(int(t * 1000), t, 0.0, 0, 0, 0, 0), t)
        v._on_attitude(M.MAVLink_attitude_message(int(t * 1000), 0, 0, math.remainder(t, math.tau), 0, 0, 0), t)
    for t in (27.0, 29.94, 25.33):
        pose = v.pose_near(t)
        assert pose is not None and abs(pose.x_m - round(t, 1)) < 1e-9
        assert abs(math.remainder(pose.yaw_rad - round(t, 1), math.tau)) < 1e-9
    assert v.pose_near(0.5) is None and v.pose_near(31.0) is None   # forgotten, and not yet heard
    # a clock that steps back forgets what it cannot place
    v._on_local(M.MAVLink_local_position_ned_message(0, 99.0, 0.0, 0, 0, 0, 0), 5.0)
    assert v.pose_near(29.9) is None
    near = v.pose_near(5.0)
    assert near is not None and near.x_m == 99.0
