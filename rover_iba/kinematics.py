"""Unicycle kinematics of a disc rover, with speed, acceleration and turn-rate limits.

The single motion model shared by the offline benchmark and the SITL. Motion is integrated in
short sub-steps and checked against the world after each: the body never passes through a
solid. On contact the rover stops where it last was clear and the step reports a collision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rover_iba.config import VehicleLimits
from rover_iba.geometry import Solids
from rover_iba.types import Pose2D, wrap_angle

MAX_SUBSTEP_M = 0.05


@dataclass(frozen=True)
class VehicleState:
    pose: Pose2D
    speed_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    collided: bool = False
    clearance_m: float | None = None  # centre to nearest solid at this pose, when it was computed


def step_vehicle(state: VehicleState, speed_cmd_mps: float, yaw_rate_cmd_radps: float,
                 dt_s: float, limits: VehicleLimits, solids: Solids | None) -> VehicleState:
    """Advance by dt_s under a (speed, turn rate) command; a collided rover stays put."""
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
