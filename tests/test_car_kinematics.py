"""The kinematic bicycle (rover_iba/kinematics.py, a car) and the car's configuration."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_iba.car_steering import lock_yaw_rate, turn_rate_request
from rover_iba.config import load_rover_config
from rover_iba.errors import ConfigError
from rover_iba.geometry import Solids, box_clearance
from rover_iba.kinematics import VehicleState, body_gap, step_vehicle
from rover_iba.types import Pose2D
from tests.conftest import CAR_TOML, ROVER_TOML

CAR = load_rover_config(CAR_TOML).vehicle


def drive(speed: float, rate: float, seconds: float, limits=CAR, state: VehicleState | None = None) -> VehicleState:
    s = state or VehicleState(Pose2D(0.0, 0.0, 0.0))
    for _ in range(round(seconds * 10)):
        s = step_vehicle(s, speed, turn_rate_request(limits, speed, rate), 0.1, limits, None)
    return s


def test_the_car_config_is_shaped_like_ardupilots_sitl_car() -> None:
    assert CAR.is_car and CAR.min_turn_radius_m == 0.9 and math.degrees(CAR.max_steer_rad) == pytest.approx(35.0)
    assert CAR.wheelbase_m == pytest.approx(0.9 * math.tan(math.radians(35.0)))
    assert CAR.body is not None and CAR.body.length_m == pytest.approx(0.75) and CAR.radius_m == pytest.approx(0.225)
    assert CAR.can_reverse and CAR.max_reverse_speed_mps == pytest.approx(0.3)


def test_the_skid_config_is_the_disc_as_before() -> None:
    v = load_rover_config(ROVER_TOML).vehicle
    assert not v.is_car and v.body is None and v.radius_m == 0.3 and not v.can_reverse


@pytest.mark.parametrize(("extra", "key"), [
    ('steering = "tank"', "vehicle.steering"),
    ("min_turn_radius_m = 0.9\nwheelbase_m = 2.0\nmax_steer_deg = 35.0", "vehicle.min_turn_radius_m"),
    ("radius_m = 0.3", "vehicle.radius_m"),
    ("can_reverse = true\nmax_reverse_speed_mps = 0.0", "vehicle.max_reverse_speed_mps"),
    ("wheelbase_m = 0.9\nmax_steer_deg = 35.0", "vehicle.wheelbase_m"),
])
def test_bad_car_configs_name_the_key(tmp_path: Path, extra: str, key: str) -> None:
    base = 'steering = "ackermann"\nlength_m = 0.75\nwidth_m = 0.45\n' if "steering" not in extra else \
        "length_m = 0.75\nwidth_m = 0.45\n"
    p = tmp_path / "v.toml"
    p.write_text(f"[vehicle]\n{base}{extra}\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_rover_config(p)
    assert err.value.key == key


def test_a_skid_rover_takes_no_car_keys(tmp_path: Path) -> None:
    p = tmp_path / "v.toml"
    p.write_text("[vehicle]\nmin_turn_radius_m = 1.0\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="ackermann"):
        load_rover_config(p)


def test_a_car_does_not_turn_at_rest() -> None:
    s = drive(0.0, 1.0, 5.0)
    assert s.pose.yaw_rad == 0.0 and s.pose.x_m == 0.0 and s.pose.y_m == 0.0


def test_full_lock_circles_at_the_minimum_turning_radius() -> None:
    s = VehicleState(Pose2D(0.0, 0.0, 0.0))
    xs, ys = [], []
    for _ in range(400):
        s = step_vehicle(s, 0.44, turn_rate_request(CAR, 0.44, 5.0), 0.1, CAR, None)
        xs.append(s.pose.x_m)
        ys.append(s.pose.y_m)
    x, y = np.array(xs[100:]), np.array(ys[100:])   # after the steering has settled
    a = np.column_stack((2 * x, 2 * y, np.ones_like(x)))         # least-squares circle (Kasa)
    cx, cy, k = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
    r = np.hypot(x - cx, y - cy)
    assert math.sqrt(k + cx * cx + cy * cy) == pytest.approx(r.mean(), rel=0.01)
    assert r.mean() == pytest.approx(CAR.min_turn_radius_m, rel=0.05)
    assert r.std() < 0.03


def test_reversing_turns_the_way_asked_and_is_capped() -> None:
    s = drive(-1.0, 0.3, 6.0)
    assert s.speed_mps == pytest.approx(-CAR.max_reverse_speed_mps)
    assert s.pose.x_m < -1.0 and s.pose.yaw_rad > 0.3      # backing up, rotating clockwise as asked


def test_a_car_that_cannot_reverse_does_not() -> None:
    limits = replace(CAR, can_reverse=False, max_reverse_speed_mps=0.0)
    s = drive(-0.3, 0.0, 3.0, limits)
    assert s.pose.x_m == 0.0 and s.speed_mps == 0.0


@settings(max_examples=60, deadline=None)
@given(speed=st.floats(-0.5, 0.6), rate=st.floats(-3.0, 3.0), seconds=st.floats(0.5, 6.0))
def test_the_car_never_turns_tighter_than_its_radius_nor_faster_than_its_limits(speed: float, rate: float,
                                                                               seconds: float) -> None:
    s = VehicleState(Pose2D(0.0, 0.0, 0.0))
    for _ in range(round(seconds * 10)):
        s = step_vehicle(s, speed, turn_rate_request(CAR, speed, rate), 0.1, CAR, None)
        assert -CAR.max_reverse_speed_mps - 1e-9 <= s.speed_mps <= CAR.max_speed_mps + 1e-9
        assert abs(s.yaw_rate_radps) <= lock_yaw_rate(CAR, s.speed_mps) + 1e-9


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-3, 3), y=st.floats(-3, 3), yaw=st.floats(-math.pi, math.pi))
def test_box_clearance_agrees_with_sampling_the_rectangle(x: float, y: float, yaw: float) -> None:
    solids = Solids([np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])], [(2.0, -2.0, 0.5)])
    box = CAR.body
    assert box is not None
    gap = box_clearance(solids, x, y, yaw, box.front_m, box.rear_m, box.half_width_m)
    u, v = np.meshgrid(np.linspace(-box.rear_m, box.front_m, 40), np.linspace(-box.half_width_m,
                                                                             box.half_width_m, 20))
    c, s = math.cos(yaw), math.sin(yaw)
    inside = [solids.clearance(x + a * c - b * s, y + a * s + b * c) for a, b in zip(u.ravel(), v.ravel(), strict=True)]
    sampled = min(inside)
    if sampled < -1e-9:
        assert gap < 0.0
    elif gap > 0.05:
        assert sampled >= gap - 1e-6       # every body point at least the gap away
        assert sampled <= gap + 0.05       # and the gap is attained (within the sampling step)


def test_the_kinematics_stop_the_car_at_its_bumper() -> None:
    solids = Solids([np.array([[3.0, -2.0], [3.5, -2.0], [3.5, 2.0], [3.0, 2.0]])], [])
    s = VehicleState(Pose2D(0.0, 0.0, 0.0))
    for _ in range(200):
        s = step_vehicle(s, 0.44, 0.0, 0.1, CAR, solids)
        if s.collided:
            break
    assert s.collided
    assert CAR.body is not None
    assert s.pose.x_m + CAR.body.front_m == pytest.approx(3.0, abs=0.06)
    assert body_gap(CAR, solids, s.pose.x_m, s.pose.y_m, s.pose.yaw_rad) >= 0.0
