"""The pose check and the range guard (rover_iba/sanity.py), and the SITL's sensor faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rover_iba.sanity import PoseCheck, RangeGuard
from rover_iba.types import Pose2D, RangeScan
from sitl.sensor_faults import SensorFault, SensorFaults


def ring(ranges: list[float] | np.ndarray, max_m: float = 12.0) -> RangeScan:
    n = len(ranges)
    b = [((i * 2 * math.pi / n) + math.pi) % (2 * math.pi) - math.pi for i in range(n)]
    return RangeScan.from_sequences(b, [2 * math.pi / n] * n, list(ranges), [0.2] * n, [max_m] * n)


def test_pose_check_flags_jumps_and_a_position_that_holds_while_driving() -> None:
    pc = PoseCheck(max_speed_mps=0.44, jump_margin_m=0.5, freeze_s=1.5)
    assert pc.check(0.0, Pose2D(0, 0, 0), 0.4) is None
    assert pc.check(0.1, Pose2D(0.04, 0, 0), 0.4) is None
    assert pc.check(0.2, Pose2D(4.04, 0, 0), 0.4) == "jump"       # 4 m in 0.1 s
    assert pc.check(0.3, Pose2D(4.08, 0, 0), 0.4) is None         # the new place is believed
    verdicts = [pc.check(0.3 + 0.1 * k, Pose2D(4.08, 0, 0), 0.4) for k in range(1, 20)]
    assert "frozen" in verdicts and verdicts.index("frozen") >= 14   # 1.5 s unchanged while told to move
    assert pc.check(2.5, Pose2D(4.08, 0, 0), 0.0) == "frozen"        # stays frozen while it holds still...
    assert pc.check(2.6, Pose2D(4.10, 0, 0), 0.0) is None            # ... until the position moves again
    standing = PoseCheck(0.44)
    assert all(standing.check(0.1 * k, Pose2D(1, 1, 0), 0.0) is None for k in range(40))  # parked: fine


def test_the_guard_remembers_a_wall_a_sensor_stops_seeing() -> None:
    g = RangeGuard(robot_radius_m=0.3, memory_s=1.5)
    wall = np.full(72, np.inf)
    wall[70:72], wall[0:3] = 2.0, 2.0             # a wall 2 m ahead (beams -10..+10 deg)
    s, n = g.filter(0.0, Pose2D(0, 0, 0), ring(wall))
    s, n = g.filter(0.1, Pose2D(0.0, 0, 0), ring(wall))   # seen twice: it enters the memory
    assert n == 0
    blind = wall.copy()
    blind[70:72], blind[0:3] = np.inf, np.inf     # the sensor now says "free" there
    s, n = g.filter(0.2, Pose2D(0.1, 0, 0), ring(blind))
    assert n >= 5 and abs(float(s.range_m[0]) - 1.9) < 0.05
    s, n = g.filter(2.0, Pose2D(0.1, 0, 0), ring(blind))   # the memory is 1.5 s: gone
    assert n == 0 and math.isinf(float(s.range_m[0]))


def test_sensor_fault_specs_and_effects() -> None:
    rng = np.random.default_rng(1)
    scan = ring(np.full(72, 3.0))
    ff = SensorFaults((SensorFault.parse("false_free:start=1,beams=350-10"),))
    assert np.all(ff.scan(scan, 0.5, rng).range_m == 3.0)
    out = ff.scan(scan, 1.5, rng).range_m
    assert int(np.isinf(out).sum()) == 5 and math.isinf(float(out[0]))
    stuck = SensorFaults((SensorFault.parse("stuck:start=1"),))
    stuck.scan(ring(np.full(72, 3.0)), 1.0, rng)
    assert np.all(stuck.scan(ring(np.full(72, 1.0)), 2.0, rng).range_m == 3.0)
    jump = SensorFaults((SensorFault.parse("gps_jump:start=1,end=2,value=4"),))
    assert jump.pose(Pose2D(1, 1, 0), 0.4, 1.5)[0] == Pose2D(5, 1, 0)
    assert jump.pose(Pose2D(1, 1, 0), 0.4, 2.5)[0] == Pose2D(1, 1, 0)
    freeze = SensorFaults((SensorFault.parse("pose_freeze:start=1,end=3"),))
    assert freeze.pose(Pose2D(1, 1, 0), 0.4, 1.0)[0] == Pose2D(1, 1, 0)
    assert freeze.pose(Pose2D(2, 1, 0.5), 0.4, 2.0) == (Pose2D(1, 1, 0.5), 0.4)
    assert freeze.pose(Pose2D(3, 1, 0), 0.4, 3.5)[0] == Pose2D(3, 1, 0)
    stop = SensorFaults((SensorFault.parse("stop:start=5"),))
    assert not stop.ranges_stopped(4.9) and stop.ranges_stopped(5.0)
    for bad in ("melt", "stuck:start=5,end=2", "noise:value=-1", "false_free:beams=x", "stop:when=3",
                "stop:since=takeoff"):
        with pytest.raises(ValueError):
            SensorFault.parse(bad)


def test_a_fault_since_arming_waits_for_the_first_arming_and_counts_from_it() -> None:
    stop = SensorFaults((SensorFault.parse("stop:since=arm,start=5,end=7"),))
    assert not stop.ranges_stopped(100.0)          # never armed: never in effect
    stop.armed(40.0)
    stop.armed(60.0)                               # only the first arming counts
    assert not stop.ranges_stopped(44.9) and stop.ranges_stopped(45.0) and not stop.ranges_stopped(47.0)
    boot = SensorFaults((SensorFault.parse("stop:since=boot,start=5"),))
    assert boot.ranges_stopped(5.0)


def test_a_lone_sudden_near_return_waits_a_tick_and_noise_is_left_alone() -> None:
    g = RangeGuard(robot_radius_m=0.3, memory_s=1.5)
    base = np.full(72, 6.0)
    g.filter(0.0, Pose2D(0, 0, 0), ring(base))
    spike = base.copy()
    spike[10] = 0.3
    s, _ = g.filter(0.1, Pose2D(0, 0, 0), ring(spike))
    assert math.isnan(float(s.range_m[10])) and g.unconfirmed == 1  # unknown the first time, not "6 m"
    s, _ = g.filter(0.2, Pose2D(0, 0, 0), ring(spike))
    assert float(s.range_m[10]) == 0.3                              # still there a tick later: it is
    rng = np.random.default_rng(3)
    noisy = RangeGuard(0.3, 1.5)
    for k in range(30):
        s, _ = noisy.filter(0.1 * k, Pose2D(0, 0, 0), ring(base * (1 + rng.normal(0, 0.05, 72))))
        r = np.asarray(s.range_m)
        assert np.all(r[np.isfinite(r)] >= 6.0 * 0.8), "the memory must not turn 5 % noise into nearer walls"
