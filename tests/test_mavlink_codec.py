"""Round trips and hostile input for the shared MAVLink layer (rover_iba.mavlink)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_iba.config import ring_layout
from rover_iba.geometry import Solids
from rover_iba.mavlink import dialect as d
from rover_iba.mavlink.codec import (
    TargetKind,
    beam_from_distance_sensor,
    beams_from_obstacle_distance,
    distance_sensor_message,
    guided_target_from_global,
    guided_target_from_local,
    local_position_ned_message,
    obstacle_distance_message,
    pose_from_local_position_ned,
    proximity_messages,
    sector_minimum,
    setpoint_message,
)
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.mavlink.geodesy import latlon_from_ned, ned_from_latlon
from rover_iba.sensing import RangeSimulator
from rover_iba.types import PlanStatus, Pose2D, RangeScan, VelocityCommand


def wire(msg: object) -> object:
    """Through real bytes, as a peer would receive it."""
    out = FrameCodec(1, 1).encode(msg)
    (back,) = FrameCodec(255, 190).feed(out)
    return back


@given(st.floats(-300, 300), st.floats(-300, 300))
def test_geodesy_round_trip(n: float, e: float) -> None:
    lat, lon = latlon_from_ned(-35.363261, 149.165230, n, e)
    n2, e2 = ned_from_latlon(-35.363261, 149.165230, lat, lon)
    assert abs(n2 - n) < 1e-3 and abs(e2 - e) < 1e-3


def test_geodesy_scale_matches_ardupilot() -> None:
    lat, _ = latlon_from_ned(0.0, 0.0, 1000.0, 0.0)
    assert lat == pytest.approx(1000.0 / 0.011131884502145034 * 1e-7)


def test_framing_counts_corruption_and_never_raises() -> None:
    tx, rx = FrameCodec(1, 1), FrameCodec(255, 190)
    good = tx.encode(M.MAVLink_heartbeat_message(10, 3, 1, 0, 3, 3))
    bad = bytearray(good)
    bad[-3] ^= 0x55
    msgs = rx.feed(bytes(bad) + good)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert rx.counters.bad_frames >= 1
    rng = np.random.default_rng(3)
    for _ in range(3000):
        chunk = bytearray(good) if rng.random() < 0.5 else bytearray(os.urandom(int(rng.integers(1, 80))))
        if rng.random() < 0.5:
            chunk[int(rng.integers(0, len(chunk)))] = int(rng.integers(0, 256))
        for m in rx.feed(bytes(chunk)):
            assert m.get_type() != "BAD_DATA"
    assert rx.counters.bad_frames > 100
    # back in sync once any half-frame the junk announced (at most 280 bytes) has been consumed
    assert "HEARTBEAT" in [m.get_type() for m in rx.feed(good * 15)]


def test_a_torn_frame_in_one_unsigned_datagram_costs_no_frame_of_the_next() -> None:
    """A UDP datagram holds whole frames: what a torn or forged one leaves half-read is junk, not
    the start of a frame the next datagram finishes (pymavlink's parser would keep it, and read
    the next datagram's genuine frame as the rest of it)."""
    rx, tx = FrameCodec(255, 190), FrameCodec(1, 1)
    heartbeat = tx.encode(M.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3))
    assert rx.feed(b"\xfd\x09junk", datagram=True) == []
    assert [m.get_type() for m in rx.feed(heartbeat, datagram=True)] == ["HEARTBEAT"]
    assert rx.counters.junk_bytes == len(b"\xfd\x09junk")
    # a stream (TCP, serial) keeps a frame split across reads
    stream = FrameCodec(255, 190)
    assert stream.feed(heartbeat[:5]) == []
    assert [m.get_type() for m in stream.feed(heartbeat[5:])] == ["HEARTBEAT"]


def test_sequence_numbers_advance_per_codec() -> None:
    tx = FrameCodec(1, 1)
    rx = FrameCodec(255, 190)
    seqs = [rx.feed(tx.encode(M.MAVLink_heartbeat_message(10, 3, 1, 0, 3, 3)))[0].get_seq() for _ in range(3)]
    assert seqs == [0, 1, 2]


def test_pose_round_trip_and_nan_refused() -> None:
    pose = Pose2D(12.5, -3.25, 1.0)
    msg = wire(local_position_ned_message(1234, pose, 0.4))
    back = pose_from_local_position_ned(msg, 1.0)
    assert back is not None and back.x_m == pytest.approx(12.5) and back.y_m == pytest.approx(-3.25)
    assert msg.vx == pytest.approx(0.4 * math.cos(1.0), abs=1e-6)
    bad = M.MAVLink_local_position_ned_message(0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert pose_from_local_position_ned(bad, 0.0) is None
    assert pose_from_local_position_ned(msg, math.inf) is None


@pytest.mark.parametrize("orientation", range(8))
def test_distance_sensor_round_trip(orientation: int) -> None:
    msg = wire(distance_sensor_message(5, 3, orientation, 4.27, 0.2, 8.0, math.radians(30)))
    beam, why = beam_from_distance_sensor(msg)
    assert beam is not None, why
    assert beam.range_m == pytest.approx(4.27, abs=0.005)
    assert beam.bearing_rad == pytest.approx(math.remainder(math.radians(45 * orientation), 2 * math.pi))
    assert beam.fov_rad == pytest.approx(math.radians(30), rel=1e-6)
    assert (beam.min_range_m, beam.max_range_m) == (0.2, 8.0)


def test_distance_sensor_free_and_invalid() -> None:
    free, _ = beam_from_distance_sensor(wire(distance_sensor_message(5, 10, 0, math.inf, 0.2, 8.0, 0.7)))
    assert free is not None and math.isinf(free.range_m)
    up = distance_sensor_message(5, d.PROXIMITY_ID_UP, d.ORIENTATION_UP, 2.0, 0.2, 8.0, 0.0)
    assert beam_from_distance_sensor(up) == (None, "not horizontal")
    swapped = M.MAVLink_distance_sensor_message(0, 800, 20, 300, 0, 1, 0, 0)
    assert beam_from_distance_sensor(swapped)[0] is None
    below = M.MAVLink_distance_sensor_message(0, 20, 800, 5, 0, 1, 0, 0)
    assert beam_from_distance_sensor(below) == (None, "below minimum")
    nan_fov = M.MAVLink_distance_sensor_message(0, 20, 800, 300, 0, 1, 2, 0, horizontal_fov=math.nan)
    beam, _ = beam_from_distance_sensor(nan_fov)
    assert beam is not None and beam.fov_rad == pytest.approx(math.radians(45))


def _scan(ranges: list[float]) -> RangeScan:
    n = len(ranges)
    bearings = [math.remainder(2 * math.pi * i / n, 2 * math.pi) for i in range(n)]
    return RangeScan.from_sequences(bearings, [2 * math.pi / n] * n, ranges, [0.2] * n, [12.0] * n)


def test_obstacle_distance_round_trip() -> None:
    rng = np.random.default_rng(0)
    ranges = list(rng.uniform(0.3, 11.5, 72))
    ranges[5], ranges[6] = math.inf, math.nan
    msg = wire(obstacle_distance_message(99, _scan(ranges)))
    assert msg.increment == 5 and msg.increment_f == pytest.approx(5.0) and msg.frame == M.MAV_FRAME_BODY_FRD
    assert msg.distances[6] == d.UINT16_MAX and msg.distances[5] == msg.max_distance + 1
    beams, invalid, _ = beams_from_obstacle_distance(msg, 0.0)
    assert invalid == 0 and len(beams) == 72  # every slot keeps its place; unknown is NaN
    by_bearing = {round(math.degrees(b.bearing_rad)) % 360: b.range_m for b in beams}
    assert math.isinf(by_bearing[25]) and math.isnan(by_bearing[30])
    for i, r in enumerate(ranges):
        if math.isfinite(r):
            assert by_bearing[(5 * i) % 360] == pytest.approx(r, abs=0.006)


def test_obstacle_distance_touching_junk_and_offset() -> None:
    distances = [d.UINT16_MAX] * 72
    distances[0], distances[1], distances[2], distances[3] = 0, 1201, 5000, 10  # touching, free, junk, < min
    distances[4] = 250
    msg = M.MAVLink_obstacle_distance_message(0, 0, distances, 0, 20, 1200, increment_f=10.0, angle_offset=-20.0,
                                              frame=M.MAV_FRAME_BODY_FRD)
    beams, invalid, _ = beams_from_obstacle_distance(msg, 0.0)
    assert len(beams) == 36 and invalid == 2
    r = [b.range_m for b in beams[:5]]
    assert r[0] == 0.0 and math.isinf(r[1]) and math.isnan(r[2]) and math.isnan(r[3]) and r[4] == 2.5
    assert math.degrees(beams[0].bearing_rad) == pytest.approx(-20.0)
    assert math.degrees(beams[4].bearing_rad) == pytest.approx(20.0)
    all_unknown = M.MAVLink_obstacle_distance_message(0, 0, [d.UINT16_MAX] * 72, 5, 20, 1200)
    assert beams_from_obstacle_distance(all_unknown, 0.0) == ([], 0, "no valid slot")


def test_obstacle_distance_north_aligned_is_rotated() -> None:
    distances = [d.UINT16_MAX] * 72
    distances[18] = 300  # 90 deg: east
    msg = M.MAVLink_obstacle_distance_message(0, 0, distances, 5, 20, 1200, increment_f=0.0,
                                              angle_offset=0.0, frame=M.MAV_FRAME_GLOBAL)
    beams, _, _ = beams_from_obstacle_distance(msg, math.radians(90))  # facing east
    (beam,) = [b for b in beams if not math.isnan(b.range_m)]
    assert beam.bearing_rad == pytest.approx(0.0, abs=1e-9) and beam.range_m == 3.0


def test_obstacle_distance_hostile_headers() -> None:
    base = dict(time_usec=0, sensor_type=0, distances=[100] * 72, min_distance=20, max_distance=1200)
    assert beams_from_obstacle_distance(M.MAVLink_obstacle_distance_message(increment=0, **base), 0.0)[0] == []
    nan_f = M.MAVLink_obstacle_distance_message(increment=0, increment_f=math.nan, **base)
    assert beams_from_obstacle_distance(nan_f, 0.0)[0] == []
    bad_off = M.MAVLink_obstacle_distance_message(increment=5, angle_offset=math.inf, **base)
    assert beams_from_obstacle_distance(bad_off, 0.0)[0] == []
    wide = M.MAVLink_obstacle_distance_message(increment=10, **base)
    assert len(beams_from_obstacle_distance(wide, 0.0)[0]) == 36  # only 360 / 10 slots used
    frame = M.MAVLink_obstacle_distance_message(increment=5, frame=M.MAV_FRAME_LOCAL_OFFSET_NED, **base)
    assert beams_from_obstacle_distance(frame, 0.0)[2] == "unsupported frame"


def test_sector_minimum_matches_an_8_sector_sensor() -> None:
    solids = Solids([np.array([[3.0, -1.0], [4.0, -1.0], [4.0, 1.0], [3.0, 1.0]])], [])
    pose = Pose2D(0.0, 0.0, 0.3)
    dense = RangeSimulator(ring_layout("l", 72, 5.0, 0.2, 12.0)).scan(solids, pose)
    eight = RangeSimulator(ring_layout("p", 8, 45.0, 0.2, 12.0)).scan(solids, pose)
    derived = sector_minimum(dense)
    np.testing.assert_allclose(derived, eight.range_m, atol=0.05)
    assert sector_minimum(_scan([math.nan] * 8))[0] != sector_minimum(_scan([math.nan] * 8))[0]  # all unknown -> nan
    msgs = proximity_messages(0, np.array([1.0, math.nan] + [math.inf] * 6), 0.2, 12.0)
    assert [m.id for m in msgs] == [10, 12, 13, 14, 15, 16, 17] and msgs[1].current_distance == 1200


def test_setpoint_message_means_speed_and_turn_rate_on_rover() -> None:
    msg = wire(setpoint_message(VelocityCommand(-0.3, 0.5, PlanStatus.RUNNING, "x"), 10, 1, 1))
    assert msg.type_mask == d.TYPE_MASK_VELOCITY_YAW_RATE and msg.coordinate_frame == M.MAV_FRAME_BODY_NED
    target, _ = guided_target_from_local(msg, Pose2D(0, 0, 1.0), 2.0)
    assert target is not None and target.kind is TargetKind.TURN_RATE_SPEED
    assert target.speed_mps == pytest.approx(-0.3) and target.yaw_rate_radps == pytest.approx(0.5)
    stop = setpoint_message(VelocityCommand(math.nan, 1.0), 0, 1, 1)
    assert stop.vx == 0.0 and stop.yaw_rate == 0.0


def _local(mask: int, frame: int = M.MAV_FRAME_LOCAL_NED, x: float = 0.0, y: float = 0.0, vx: float = 0.0,
           vy: float = 0.0, yaw: float = 0.0, yaw_rate: float = 0.0) -> object:
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, x, y, 0, vx, vy, 0, 0, 0, 0,
                                                           yaw, yaw_rate)


@pytest.mark.parametrize("mask", [d.TYPE_MASK_VELOCITY, d.TYPE_MASK_VELOCITY_ALT])
def test_velocity_only_masks_steer_along_the_vector(mask: int) -> None:
    t, _ = guided_target_from_local(_local(mask, vx=0.0, vy=3.0), Pose2D(0, 0, 0), 2.0)
    assert t is not None and t.kind is TargetKind.HEADING_SPEED
    assert t.heading_rad == pytest.approx(math.pi / 2) and t.speed_mps == 2.0  # capped
    body, _ = guided_target_from_local(_local(mask, M.MAV_FRAME_BODY_NED, vx=1.0), Pose2D(0, 0, 1.0), 2.0)
    assert body is not None and body.heading_rad == pytest.approx(1.0)


def test_velocity_yaw_and_position_masks() -> None:
    t, _ = guided_target_from_local(_local(d.TYPE_MASK_VELOCITY_YAW, vx=1.0, yaw=-1.2), Pose2D(0, 0, 0), 5.0)
    assert t is not None and t.kind is TargetKind.HEADING_SPEED and t.heading_rad == pytest.approx(-1.2)
    p, _ = guided_target_from_local(_local(d.TYPE_MASK_POSITION, x=5.0, y=-2.0, vx=9.0), Pose2D(1, 1, 0), 5.0)
    assert p is not None and p.kind is TargetKind.POSITION and (p.north_m, p.east_m) == (5.0, -2.0)
    off, _ = guided_target_from_local(_local(d.TYPE_MASK_POSITION, M.MAV_FRAME_LOCAL_OFFSET_NED, x=1.0),
                                      Pose2D(1, 1, 0), 5.0)
    assert off is not None and (off.north_m, off.east_m) == (2.0, 1.0)
    body, _ = guided_target_from_local(_local(d.TYPE_MASK_POSITION, M.MAV_FRAME_BODY_OFFSET_NED, x=2.0),
                                       Pose2D(1, 1, math.pi / 2), 5.0)
    assert body is not None and body.north_m == pytest.approx(1.0) and body.east_m == pytest.approx(3.0)


@pytest.mark.parametrize(("msg", "reason"), [
    (_local(0x0DC7 & ~d.ACC_IGNORE, vx=1.0), "acceleration not ignored"),
    (_local(d.TYPE_MASK_VELOCITY, vx=math.nan), "non-finite velocity"),
    (_local(d.TYPE_MASK_VELOCITY_YAW_RATE, vx=1.0, yaw_rate=math.inf), "non-finite yaw rate"),
    (_local(d.TYPE_MASK_POSITION, x=math.nan), "bad position"),
    (_local(d.TYPE_MASK_VELOCITY, frame=M.MAV_FRAME_GLOBAL_INT, vx=1.0), "unsupported frame"),
    (_local(0x0FFF), "nothing to consume"),
])
def test_ignored_targets_say_why(msg: object, reason: str) -> None:
    assert guided_target_from_local(msg, Pose2D(0, 0, 0), 2.0) == (None, reason)


def test_global_position_target() -> None:
    lat, lon = latlon_from_ned(-35.0, 149.0, 10.0, -4.0)
    msg = M.MAVLink_set_position_target_global_int_message(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                           d.TYPE_MASK_POSITION, int(lat * 1e7), int(lon * 1e7),
                                                           0, 0, 0, 0, 0, 0, 0, 0, 0)
    t, _ = guided_target_from_global(msg, -35.0, 149.0, 2.0)
    assert t is not None and t.north_m == pytest.approx(10.0, abs=0.02) and t.east_m == pytest.approx(-4.0, abs=0.02)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0xFFFF), st.sampled_from([0, 1, 7, 8, 9, 12, 21]),
       st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32)), min_size=9, max_size=9))
def test_guided_target_decode_is_total(mask: int, frame: int, f: list[float]) -> None:
    msg = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, f[0], f[1], 0, f[2], f[3], 0,
                                                          f[4], f[5], 0, f[6], f[7])
    target, why = guided_target_from_local(msg, Pose2D(0, 0, 0), 2.0)
    if target is not None:
        values = (target.speed_mps, target.heading_rad, target.yaw_rate_radps, target.north_m, target.east_m)
        assert all(math.isfinite(v) for v in values)
        assert abs(target.speed_mps) <= 2.0
    else:
        assert why
