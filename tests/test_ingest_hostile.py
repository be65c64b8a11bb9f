"""Hostile frames into the ingest path (issue 6): 40,000 mutated frames (the script does a
million; 100,000 here took 45 s of make test on the 2-core machine), and frames from systems and
components that are not the autopilot."""

from __future__ import annotations

import math

import numpy as np

from rover_iba.clock import Clock
from rover_iba.link.transport import MemoryTransport
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink.codec import distance_sensor_message, local_position_ned_message
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.types import Pose2D
from sitl.rigs.fuzz import run


def test_40k_mutated_frames_no_crash_no_non_finite_every_message_accounted() -> None:
    result = run(40_000, seed=7)
    failures = {k: v for k, v in result["failures"].items() if not k.startswith("not encodable")}
    assert failures == {}, failures
    assert result["accounted"], (result["delivered"], result["outcomes"])
    # seed 7 measured: 13,318 bad frames, 19,614 applied, 7,223 dropped, 1,999 planner steps (2,000 at
    # most: a step every 20 frames), no frame left not encodable
    assert result["codec"]["bad_frames"] > 10_000          # the byte-level mutations were seen and counted
    assert result["outcomes"]["dropped"] > 4_000 and result["outcomes"]["applied"] > 10_000
    assert result["planner_steps"] > 1_000
    assert result["failures"].get("not encodable (skipped)", 0) < 400


def _vehicle() -> tuple[Vehicle, FrameCodec]:
    a, _ = MemoryTransport.pair()
    v = Vehicle(a, Clock())
    ap = FrameCodec(1, 1)
    for msg in (M.MAVLink_heartbeat_message(10, 3, 129, 15, 4, 3),
                local_position_ned_message(0, Pose2D(3.0, 4.0, 0.5), 0.0),
                M.MAVLink_attitude_message(0, 0, 0, 0.5, 0, 0, 0),
                distance_sensor_message(0, 10, 0, 5.0, 0.2, 8.0, math.radians(45))):
        for m in v.codec.feed(ap.encode(msg)):
            v._dispatch(m, 1.0)
    return v, ap


def _state(v: Vehicle) -> tuple[object, ...]:
    pose, _ = v.pose(1.0)
    snap = v.range_snapshot(1.0)
    assert snap is not None
    return (pose, v.mode, v.armed, v.ekf_flags, v.origin, v.home, tuple(np.nan_to_num(snap.scan.range_m, nan=-1.0)))


def test_frames_from_other_systems_or_components_never_change_what_the_planner_sees() -> None:
    v, _ = _vehicle()
    before = _state(v)
    hostile = [M.MAVLink_heartbeat_message(10, 3, 1, 0, 4, 3),                      # "MANUAL, disarmed"
               local_position_ned_message(0, Pose2D(40.0, 40.0, 2.0), 0.0),
               M.MAVLink_attitude_message(0, 0, 0, -2.0, 0, 0, 0),
               M.MAVLink_ekf_status_report_message(0, 0, 0, 0, 0, 0),
               M.MAVLink_gps_global_origin_message(10_000_000, 10_000_000, 0, 0),
               M.MAVLink_home_position_message(10_000_000, 10_000_000, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0)]
    ranges = [distance_sensor_message(0, 10, 0, 0.3, 0.2, 8.0, math.radians(45))]
    for system, component, msgs in ((2, 1, hostile + ranges),       # another vehicle
                                    (255, 190, hostile + ranges),   # a ground station
                                    (1, 190, hostile),              # a GCS sharing our system id
                                    (1, 191, hostile),              # another companion on the vehicle
                                    (1, 154, hostile)):             # a gimbal
        codec = FrameCodec(system, component)
        for msg in msgs:
            for m in v.codec.feed(codec.encode(msg)):
                v._dispatch(m, 1.0)
    assert _state(v) == before
    assert v.dropped["other system"] == 2 * len(hostile + ranges)
    assert v.dropped["other component"] == 3 * len(hostile)


def test_with_range_components_set_ranges_from_any_other_component_are_dropped() -> None:
    a, _ = MemoryTransport.pair()
    v = Vehicle(a, Clock(), range_components=frozenset({1, 158}))
    ap, lidar, intruder = FrameCodec(1, 1), FrameCodec(1, 158), FrameCodec(1, 190)
    for codec, msg in ((ap, M.MAVLink_heartbeat_message(10, 3, 129, 15, 4, 3)),
                       (lidar, distance_sensor_message(0, 10, 0, 5.0, 0.2, 8.0, math.radians(45))),
                       (intruder, distance_sensor_message(0, 11, 1, 0.3, 0.2, 8.0, math.radians(45)))):
        for m in v.codec.feed(codec.encode(msg)):
            v._dispatch(m, 1.0)
    snap = v.range_snapshot(1.0)
    assert snap is not None and len(snap.scan) == 1 and float(snap.scan.range_m[0]) == 5.0
    assert v.dropped["ranges from another component"] == 1
