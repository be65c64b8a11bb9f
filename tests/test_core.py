"""Unit tests of the shared core: geometry, kinematics, sensing, config and the planner contract."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rover_iba.config import VehicleLimits, load_rover_config, load_sensor_layout, ring_layout
from rover_iba.errors import ConfigError, PlanningError
from rover_iba.geometry import Solids, polygon_is_simple
from rover_iba.kinematics import VehicleState, step_vehicle
from rover_iba.planners import PLANNER_NAMES, make_planner
from rover_iba.planners.base import PlannerParams
from rover_iba.sensing import RangeSimulator
from rover_iba.types import Observation, PlanStatus, Point2D, Pose2D, RangeScan, wrap_angle

from .conftest import ARDUPILOT8, LIDAR72, ROVER_TOML

BOX = np.array([[10.0, -5.0], [12.0, -5.0], [12.0, 5.0], [10.0, 5.0]])


def test_wrap_angle_range() -> None:
    for a in np.linspace(-20, 20, 401):
        w = wrap_angle(float(a))
        assert -math.pi < w <= math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert wrap_angle(-math.pi) == math.pi


def test_ray_cast_hits_box_and_circle() -> None:
    s = Solids([BOX], [(20.0, 3.0, 1.5)])
    r = s.ray_cast(0.0, 0.0, np.array([0.0, math.pi / 2, math.pi]), 50.0)
    assert r[0] == pytest.approx(10.0)
    assert math.isinf(r[1]) and math.isinf(r[2])
    assert s.ray_cast(15.0, 3.0, np.array([0.0]), 50.0)[0] == pytest.approx(3.5)
    assert math.isinf(s.ray_cast(0.0, 0.0, np.array([0.0]), 9.0)[0])  # beyond max range


def test_clearance_sign_and_boundary() -> None:
    boundary = np.array([[-10.0, -10.0], [30.0, -10.0], [30.0, 10.0], [-10.0, 10.0]])
    s = Solids([BOX], [], boundary)
    assert s.clearance(0.0, 0.0) == pytest.approx(10.0)
    assert s.clearance(11.0, 0.0) < 0.0
    assert s.clearance(40.0, 0.0) < 0.0  # outside the boundary is solid
    assert s.clearance(29.0, 0.0) == pytest.approx(1.0)


def test_polygon_simplicity() -> None:
    assert polygon_is_simple(BOX)
    assert not polygon_is_simple(np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]))


def test_kinematics_limits_and_no_wall_penetration() -> None:
    limits = VehicleLimits()
    solids = Solids([BOX], [])
    state = VehicleState(Pose2D(0.0, 0.0, 0.0))
    for _ in range(20):
        state = step_vehicle(state, 5.0, 5.0, 0.1, limits, None)
    assert state.speed_mps <= limits.max_speed_mps + 1e-12
    assert state.yaw_rate_radps <= limits.max_yaw_rate_radps + 1e-12
    state = VehicleState(Pose2D(8.0, 0.0, 0.0))
    for _ in range(200):
        state = step_vehicle(state, 1.0, 0.0, 0.1, limits, solids)
        assert solids.clearance(state.pose.x_m, state.pose.y_m) >= limits.radius_m
    assert state.collided


def test_kinematics_refuses_non_finite_commands() -> None:
    state = VehicleState(Pose2D(0.0, 0.0, 0.0))
    nxt = step_vehicle(state, math.nan, math.inf, 0.1, VehicleLimits(), None)
    assert nxt.pose == state.pose and nxt.speed_mps == 0.0


def test_sensing_noise_is_seeded_and_dropouts_are_nan() -> None:
    layout = ring_layout("t", 36, 10.0, 0.2, 12.0, noise_sigma_frac=0.05, dropout_prob=0.3)
    sim = RangeSimulator(layout)
    solids = Solids([BOX], [])
    a = sim.scan(solids, Pose2D(0, 0, 0), np.random.default_rng(3)).range_m
    b = sim.scan(solids, Pose2D(0, 0, 0), np.random.default_rng(3)).range_m
    c = sim.scan(solids, Pose2D(0, 0, 0), np.random.default_rng(4)).range_m
    assert np.array_equal(a, b, equal_nan=True)
    assert not np.array_equal(a, c, equal_nan=True)
    assert np.isnan(a).any()


def test_sector_reports_nearest_return_in_its_fov() -> None:
    sim = RangeSimulator(load_sensor_layout(ARDUPILOT8))
    solids = Solids([np.array([[3.0, 1.0], [4.0, 1.0], [4.0, 2.0], [3.0, 2.0]])], [])
    scan = sim.scan(solids, Pose2D(0, 0, 0))
    # The box's nearest corner (3, 1) lies 18 deg right of the nose: inside sector 0 (+-22.5 deg).
    assert scan.range_m[0] == pytest.approx(math.hypot(3.0, 1.0), rel=0.02)


def test_config_loads_and_rejects_bad_values(tmp_path: pytest.TempPathFactory) -> None:
    cfg = load_rover_config(ROVER_TOML, LIDAR72)
    assert cfg.vehicle.radius_m == 0.3 and len(cfg.sensors.beams) == 72
    assert len(load_sensor_layout(ARDUPILOT8).beams) == 8
    bad = tmp_path / "bad.toml"  # type: ignore[operator]
    bad.write_text('[vehicle]\nradius_m = -1.0\n[sensors]\nlayout = "x"\n')
    with pytest.raises(ConfigError, match=r"bad\.toml: vehicle\.radius_m"):
        load_rover_config(bad)
    bad.write_text('[vehicle]\nradius_m = nan\n')
    with pytest.raises(ConfigError, match="finite"):
        load_rover_config(bad)
    bad.write_text('[vehicle]\nwheels = 4\n')
    with pytest.raises(ConfigError, match="unknown key"):
        load_rover_config(bad)


def test_unknown_planner_name_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="expected one of"):
        make_planner("bug3")


@pytest.mark.parametrize("name", PLANNER_NAMES)
def test_step_before_reset_raises(name: str) -> None:
    planner = make_planner(name, params=PlannerParams())
    scan = RangeScan.from_sequences([0.0], [0.1], [math.inf], [0.2], [12.0])
    with pytest.raises(PlanningError):
        planner.step(Observation(0.0, Pose2D(0, 0, 0), scan))


@pytest.mark.parametrize("name", PLANNER_NAMES)
def test_all_unknown_readings_never_drive_forward(name: str) -> None:
    """A scan with no valid reading is unknown, not free: the planner must not drive."""
    planner = make_planner(name, params=PlannerParams())
    planner.reset(Pose2D(0, 0, 0), Point2D(20.0, 0.0))
    n = 72
    scan = RangeScan.from_sequences(np.linspace(-math.pi, math.pi, n, endpoint=False),
                                    np.full(n, math.radians(5)), np.full(n, math.nan),
                                    np.full(n, 0.2), np.full(n, 12.0))
    for i in range(5):
        cmd = planner.step(Observation(0.1 * i, Pose2D(0, 0, 0), scan))
        assert cmd.speed_mps == 0.0
        assert cmd.status is PlanStatus.RUNNING or cmd.status is PlanStatus.UNREACHABLE


@pytest.mark.parametrize("name", PLANNER_NAMES)
def test_reached_when_at_goal(name: str) -> None:
    planner = make_planner(name, params=PlannerParams())
    planner.reset(Pose2D(0, 0, 0), Point2D(0.1, 0.0))
    scan = RangeScan.from_sequences([0.0], [0.1], [math.inf], [0.2], [12.0])
    cmd = planner.step(Observation(0.0, Pose2D(0, 0, 0), scan))
    assert cmd.status is PlanStatus.REACHED and cmd.speed_mps == 0.0
