"""The motion models shared by the offline benchmark and the SITL: a unicycle (skid steering,
a disc that turns in place) and a kinematic bicycle (a car, ``steering = "ackermann"``).

Both take the same (speed, turn rate) command a GUIDED ArduPilot Rover takes (type_mask 1479),
with speed, acceleration and turn-rate limits. The car's pose point is the middle of its rear
axle: ``x' = v cos(yaw)``, ``y' = v sin(yaw)``, ``yaw' = v tan(steer) / wheelbase`` (the
kinematic bicycle, e.g. Rajamani, *Vehicle Dynamics and Control*, 2nd ed., section 2.2), so it
cannot yaw at rest and never tighter than ``min_turn_radius_m``; its steering follows the turn-rate
target as ArduPilot Rover steers a car (:mod:`rover_iba.car_steering`); it reverses (negative
speed) down to ``-max_reverse_speed_mps`` where ``can_reverse``; its body is the configured
rectangle.

Motion is integrated in short sub-steps and checked against the world after each: the body never
passes through a solid. On contact the rover stops where it last was clear and the step reports a
collision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rover_iba.car_steering import autopilot_steering, limited_target, yaw_rate_of_output
from rover_iba.config import VehicleLimits
from rover_iba.geometry import Solids, box_clearance
from rover_iba.types import Pose2D, wrap_angle

MAX_SUBSTEP_M = 0.05


@dataclass(frozen=True)
class VehicleState:
    pose: Pose2D
    speed_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    collided: bool = False
    clearance_m: float | None = None  # centre to nearest solid at this pose, when it was computed
    steer_output: float = 0.0         # car: steering, -1..1 of the wheel lock (positive turns right)
    desired_rate_radps: float = 0.0   # car: the autopilot's slewed turn-rate target


CAR_SUBSTEP_S = 0.02                  # ArduPilot Rover's 50 Hz steering loop


def car_body(limits: VehicleLimits) -> tuple[float, float, float] | None:
    """A car's rectangle as (front, rear, half width) from the rear axle; None for the disc."""
    box = limits.body
    return (box.front_m, box.rear_m, box.half_width_m) if limits.is_car and box is not None else None


def body_gap(limits: VehicleLimits, solids: Solids, x: float, y: float, yaw: float) -> float:
    """Gap between the body (the disc, or the car's rectangle) and the nearest solid; < 0: overlap."""
    box = limits.body
    if limits.is_car and box is not None:
        return box_clearance(solids, x, y, yaw, box.front_m, box.rear_m, box.half_width_m)
    return solids.clearance(x, y) - limits.radius_m


def step_vehicle(state: VehicleState, speed_cmd_mps: float, yaw_rate_cmd_radps: float,
                 dt_s: float, limits: VehicleLimits, solids: Solids | None) -> VehicleState:
    """Advance by dt_s under a (speed, turn rate) command; a collided rover stays put."""
    if limits.is_car:
        return step_car(state, speed_cmd_mps, yaw_rate_cmd_radps, dt_s, limits, solids)
    if state.collided:
        return VehicleState(state.pose, 0.0, 0.0, True)
    if not (math.isfinite(speed_cmd_mps) and math.isfinite(yaw_rate_cmd_radps)):
        speed_cmd_mps, yaw_rate_cmd_radps = 0.0, 0.0  # a non-finite command means stop
    target = max(-limits.max_speed_mps, min(limits.max_speed_mps, speed_cmd_mps))
    dv_max = (limits.max_accel_mps2 if abs(target) > abs(state.speed_mps)
              else limits.max_decel_mps2) * dt_s
    speed = state.speed_mps + max(-dv_max, min(dv_max, target - state.speed_mps))
    yaw_rate = max(-limits.max_yaw_rate_radps, min(limits.max_yaw_rate_radps, yaw_rate_cmd_radps))
    n = max(1, math.ceil(abs(speed) * dt_s / MAX_SUBSTEP_M))
    h = dt_s / n
    x, y, yaw = state.pose.x_m, state.pose.y_m, state.pose.yaw_rad
    clearance = state.clearance_m
    for _ in range(n):
        mid = yaw + 0.5 * yaw_rate * h
        nx = x + speed * h * math.cos(mid)
        ny = y + speed * h * math.sin(mid)
        if solids is not None and speed != 0.0:
            next_clearance = solids.clearance(nx, ny)
            if next_clearance < limits.radius_m:
                return VehicleState(Pose2D(x, y, wrap_angle(yaw)), 0.0, 0.0, True, clearance)
            clearance = next_clearance
        x, y, yaw = nx, ny, yaw + yaw_rate * h
    return VehicleState(Pose2D(x, y, wrap_angle(yaw)), speed, yaw_rate, False, clearance)


def step_car(state: VehicleState, speed_cmd_mps: float, yaw_rate_cmd_radps: float, dt_s: float,
             limits: VehicleLimits, solids: Solids | None) -> VehicleState:
    """The kinematic bicycle under ArduPilot's steering (see the module docstring). The state's
    ``clearance_m`` is the body's gap (not the centre's distance) for a car."""
    if state.collided:
        return VehicleState(state.pose, 0.0, 0.0, True, state.clearance_m, state.steer_output, 0.0)
    if not (math.isfinite(speed_cmd_mps) and math.isfinite(yaw_rate_cmd_radps)):
        speed_cmd_mps, yaw_rate_cmd_radps = 0.0, 0.0
    back = limits.max_reverse_speed_mps if limits.can_reverse else 0.0
    target = max(-back, min(limits.max_speed_mps, speed_cmd_mps))
    n = max(1, math.ceil(dt_s / CAR_SUBSTEP_S - 1e-9))
    h = dt_s / n
    x, y, yaw = state.pose.x_m, state.pose.y_m, state.pose.yaw_rad
    speed, rate, out, want = state.speed_mps, state.yaw_rate_radps, state.steer_output, state.desired_rate_radps
    clearance = state.clearance_m
    for _ in range(n):
        dv_max = (limits.max_accel_mps2 if abs(target) > abs(speed) and target * speed >= 0.0
                  else limits.max_decel_mps2) * h
        speed += max(-dv_max, min(dv_max, target - speed))
        want = limited_target(yaw_rate_cmd_radps, want, speed, h)
        out = autopilot_steering(limits, want, rate, speed)
        rate = yaw_rate_of_output(limits, out, speed)
        m = max(1, math.ceil(abs(speed) * h / MAX_SUBSTEP_M))
        for _ in range(m):
            g = h / m
            mid = yaw + 0.5 * rate * g
            nx = x + speed * g * math.cos(mid)
            ny = y + speed * g * math.sin(mid)
            nyaw = yaw + rate * g
            if solids is not None and speed != 0.0:
                gap = body_gap(limits, solids, nx, ny, nyaw)
                if gap < 0.0:
                    return VehicleState(Pose2D(x, y, wrap_angle(yaw)), 0.0, 0.0, True, clearance, out, 0.0)
                clearance = gap
            x, y, yaw = nx, ny, nyaw
    return VehicleState(Pose2D(x, y, wrap_angle(yaw)), speed, rate, False, clearance, out, want)
