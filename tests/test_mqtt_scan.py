"""The scan topic's encoding and rate limit (rover_iba/mqtt/scan.py), sans-IO."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_iba.config import ring_layout
from rover_iba.mqtt.protocol import Topics
from rover_iba.mqtt.scan import SCAN_MAX_BYTES, ScanSchedule, scan_payload, scan_points
from rover_iba.sensing import RangeSimulator
from rover_iba.types import Pose2D, RangeScan
from rover_iba.world import load_world
from tests.conftest import WORLDS


def _scan(ranges: list[float], bearings_deg: list[float], max_range_m: float = 12.0) -> RangeScan:
    n = len(ranges)
    return RangeScan.from_sequences([math.radians(b) for b in bearings_deg], [0.1] * n, ranges, [0.2] * n,
                                    [max_range_m] * n)


def test_the_topic() -> None:
    assert Topics.for_vehicle("rover1").scan == "rover-iba/rover1/scan"


def test_points_are_in_local_ned_with_body_bearings_clockwise_from_the_nose() -> None:
    # heading east (yaw 90 deg): the nose return lies east, a return 90 deg to the right lies south
    pose = Pose2D(10.0, -5.0, math.radians(90.0))
    pts = scan_points(pose, _scan([2.0, 3.0, math.inf, math.nan], [0.0, 90.0, 180.0, -90.0]))
    assert len(pts) == 2, "no return (inf) and no reading (nan) give no point"
    assert pts[0] == pytest.approx((10.0, -3.0))
    assert pts[1] == pytest.approx((7.0, -5.0))


@pytest.mark.parametrize("pose", [Pose2D(2.0, 0.5, 0.0), Pose2D(6.0, -4.0, 0.7), Pose2D(3.0, 6.5, -2.4)],
                         ids=["north", "north-east", "south-west"])
def test_points_of_a_simulated_lidar_lie_on_the_obstacles_it_sees(pose: Pose2D) -> None:
    world = load_world(WORLDS / "single-block.toml")
    sim = RangeSimulator(ring_layout("pencil", 72, 0.0, 0.2, 12.0))  # one ray per beam: hits exactly on edges
    scan = sim.scan(world.solids, pose)
    doc = json.loads(scan_payload(3.0, pose, scan))
    assert doc["beams"] == 72 and doc["step"] == 1
    assert doc["returns"] == int(np.isfinite(scan.range_m).sum()) == len(doc["points"]) > 5
    for north, east in doc["points"]:
        assert world.solids.surface_distance(north, east) < 0.02, (north, east)
        assert math.hypot(north - pose.x_m, east - pose.y_m) <= 12.0 + 0.01


def test_the_payload_is_compact_json_with_the_pose_it_was_read_at() -> None:
    pose = Pose2D(1.234567, -2.345678, math.radians(-30.0))
    doc = json.loads(scan_payload(41.2468, pose, _scan([1.0], [0.0])))
    assert doc == {"t_s": 41.247, "x_m": 1.23, "y_m": -2.35, "heading_deg": 330.0, "max_range_m": 12.0,
                   "beams": 1, "returns": 1, "step": 1, "points": [[pytest.approx(2.1), pytest.approx(-2.85)]]}
    raw = scan_payload(41.2468, pose, _scan([1.0], [0.0]))
    assert b" " not in raw, "no padding"


def test_a_72_beam_picture_fits_whole_and_a_dense_one_is_thinned_under_the_limit() -> None:
    far = Pose2D(-512.345, 987.654, 0.1)    # long coordinates: the most bytes per point
    lidar72 = _scan([11.987] * 72, [i * 5.0 for i in range(72)])
    doc = json.loads(scan_payload(1e5, far, lidar72))
    assert doc["step"] == 1 and len(doc["points"]) == 72
    dense = _scan([11.987] * 720, [i * 0.5 for i in range(720)])
    raw = scan_payload(1e5, far, dense)
    doc = json.loads(raw)
    assert len(raw) <= SCAN_MAX_BYTES < 2048 - 64
    assert doc["returns"] == 720 and doc["step"] > 1
    whole = json.loads(scan_payload(1e5, far, dense, max_bytes=10**6))
    assert whole["step"] == 1 and doc["points"] == whole["points"][::doc["step"]]
    # the smallest step that fits: one less would not have
    finer = dict(doc, step=doc["step"] - 1, points=whole["points"][::doc["step"] - 1])
    assert len(json.dumps(finer, separators=(",", ":"))) > SCAN_MAX_BYTES


@given(st.lists(st.one_of(st.floats(0.2, 50.0), st.just(math.inf), st.just(math.nan)), max_size=400),
       st.floats(-1e5, 1e5), st.floats(-1e5, 1e5), st.floats(-10.0, 10.0), st.integers(256, 4096))
@settings(max_examples=150, deadline=None)
def test_any_picture_encodes_within_any_budget(ranges: list[float], x: float, y: float, yaw: float,
                                               budget: int) -> None:
    scan = _scan(ranges, [i * 360.0 / max(1, len(ranges)) for i in range(len(ranges))], 50.0)
    raw = scan_payload(12.5, Pose2D(x, y, yaw), scan, max_bytes=budget)
    assert len(raw) <= budget
    doc = json.loads(raw)
    assert doc["returns"] == sum(1 for r in ranges if math.isfinite(r))
    if doc["points"]:
        assert len(doc["points"]) == len(range(0, doc["returns"], doc["step"]))
    assert all(math.isfinite(v) for p in doc["points"] for v in p)


def test_without_a_picture_or_a_pose_the_scan_is_empty() -> None:
    for pose, scan in ((None, _scan([1.0], [0.0])), (Pose2D(0.0, 0.0, 0.0), None),
                       (Pose2D(math.nan, 0.0, 0.0), _scan([1.0], [0.0]))):
        doc = json.loads(scan_payload(2.0, pose, scan))
        assert doc["points"] == [] and doc["beams"] == 0 and doc["x_m"] is None
    with pytest.raises(ValueError):
        scan_payload(0.0, None, None, max_bytes=100)


def test_the_schedule_lets_one_scan_through_per_period() -> None:
    s = ScanSchedule(2.0)
    sent = [t / 100 for t in range(0, 1001) if s.due(t / 100)]   # asked every 10 ms for 10 s
    assert len(sent) == 21 and sent[:3] == [0.0, 0.5, 1.0]
    off = ScanSchedule(0.0)
    assert not any(off.due(t) for t in (0.0, 1.0, 1e9))
    for bad in (2.5, -1.0, math.nan):
        with pytest.raises(ValueError):
            ScanSchedule(bad)


@given(st.lists(st.floats(0.0, 1000.0), max_size=300), st.floats(0.1, 2.0))
@settings(max_examples=200, deadline=None)
def test_the_schedule_never_sends_two_scans_closer_than_its_period(times: list[float], rate_hz: float) -> None:
    s = ScanSchedule(rate_hz)
    sent = [t for t in sorted(times) if s.due(t)]
    assert all(b - a >= 1.0 / rate_hz - 1e-9 for a, b in itertools.pairwise(sent))
    if times:
        assert sent[0] == min(times), "the first one goes at once"
        assert s.next_s() == pytest.approx(sent[-1] + 1.0 / rate_hz)
