"""The planner contract, shared parameters and the registry of planners by name."""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, replace
from typing import Protocol

from rover_iba.config import PlannerSettings, VehicleLimits
from rover_iba.errors import ConfigError
from rover_iba.types import Observation, Point2D, Pose2D, VelocityCommand


@dataclass(frozen=True)
class PlannerParams:
    """Every tunable of the shared perception, follower and leave logic, with units."""

    radius_m: float = 0.3
    max_speed_mps: float = 0.44
    max_yaw_rate_radps: float = math.radians(90.0)
    max_decel_mps2: float = 1.0
    goal_tolerance_m: float = 0.3
    follow_margin_m: float = 0.45      # preferred body-to-wall gap while following
    min_margin_m: float = 0.08         # hard floor on the body-to-wall gap
    goal_margin_m: float = 0.12        # corridor margin for "the way to the goal is free"
    meet_distance_m: float = 1.0       # obstacle "met" when the goal corridor is blocked this close
    follow_lookahead_m: float = 1.0    # corridor length the follower keeps free
    near_range_m: float = 3.0          # points farther than this don't steer the follower
    heading_step_rad: float = math.radians(3.0)
    reading_hold_s: float = 0.5        # a missing reading keeps the last valid one this long
    leave_confirm_steps: int = 2       # a leave condition must hold this many steps in a row
    loop_radius_m: float = 0.6         # back within this of the hit point = loop closed
    progress_step_m: float = 0.3       # DistBug's "step": minimum progress a leave must promise
    yaw_gain_per_s: float = 2.5
    carve_history: int = 10            # scans whose free cones carve wide-sector arcs (1 s at 10 Hz)
    carve_tolerance_m: float = 0.05    # a point must lie this much inside a free cone to go...
    carve_tolerance_frac: float = 0.06  # ...plus this fraction of that reading (3 sigma of 2 % noise)
    max_travel_factor: float = 0.0     # >0: unreachable after this many x straight-line travel
    setpoint_lifetime_s: float = 0.0   # >0: every command safe to run this long, then brake (setpoint_safety.py)
    memory: bool = True                # iba: remember what was sensed (planners/memory.py) ...
    memory_side_choice: bool = True    # ... and choose the side by the shortest way round it
    memory_leave: bool = True          # ... and never leave toward a remembered obstacle
    memory_loop: bool = True           # ... and after a circuit or a stall: the known way, or a proof
    memory_age_s: float = 900.0        # an obstacle not seen again this long is forgotten
    route_lookahead_m: float = 2.0     # ROUTE mode steers at the way's point this far on
    memory_lookahead_m: float = 0.0    # iba: the goal line blocked in memory this close: the known way (0: off)
    doorway_leave: bool = False        # iba: also leave through a doorway beside the wall (planners/doorway.py)
    car: bool = False                  # Ackermann steering: no turn at rest, arcs no tighter than ...
    min_turn_radius_m: float = 0.0     # ... this; its body a rectangle (radius_m its half width) ...
    body_front_m: float = 0.0          # ... from the pose point (rear axle) to the front bumper ...
    body_rear_m: float = 0.0           # ... and to the rear bumper
    max_reverse_speed_mps: float = 0.0  # car: reverses (a three-point turn) up to this; 0: never
    car_steer_blend: float = 0.0       # car: the autopilot may still be steering at this much of ...
    #                                    the last curvature when a new one is sent (0: none, 1: all)

    @classmethod
    def from_config(cls, vehicle: VehicleLimits, settings: PlannerSettings,
                    setpoint_lifetime_s: float = 0.0) -> PlannerParams:
        params = cls(setpoint_lifetime_s=setpoint_lifetime_s, radius_m=vehicle.radius_m,
                     max_speed_mps=vehicle.max_speed_mps,
                     max_yaw_rate_radps=vehicle.max_yaw_rate_radps,
                     max_decel_mps2=vehicle.max_decel_mps2,
                     goal_tolerance_m=settings.goal_tolerance_m,
                     follow_margin_m=settings.follow_margin_m, min_margin_m=settings.min_margin_m,
                     max_travel_factor=settings.max_travel_factor)
        if not (vehicle.is_car and vehicle.body is not None):
            return params
        box = vehicle.body
        reach = box.front_m - box.half_width_m   # meet and look-ahead distances count from the front bumper
        return replace(params, car=True, min_turn_radius_m=vehicle.min_turn_radius_m, body_front_m=box.front_m,
                       body_rear_m=box.rear_m, car_steer_blend=1.0,
                       max_reverse_speed_mps=vehicle.max_reverse_speed_mps if vehicle.can_reverse else 0.0,
                       meet_distance_m=params.meet_distance_m + reach,
                       follow_lookahead_m=params.follow_lookahead_m + reach)


class Planner(Protocol):
    """A pure, deterministic state machine: ``reset`` once per goal, then ``step`` per tick."""

    name: str

    def reset(self, start: Pose2D, goal: Point2D) -> None: ...

    def step(self, observation: Observation) -> VelocityCommand: ...


# name -> (module, class, keyword arguments)
_REGISTRY: dict[str, tuple[str, str, dict[str, bool]]] = {
    "bug1": ("rover_iba.planners.bug1", "Bug1", {}),
    "bug2": ("rover_iba.planners.bug2", "Bug2", {}),
    "distbug": ("rover_iba.planners.distbug", "DistBug", {}),
    "tangentbug": ("rover_iba.planners.tangent_bug", "TangentBug", {}),
    "iba": ("rover_iba.planners.iba", "IntelligentBug", {"paper_rules": False}),
    "iba-nomem": ("rover_iba.planners.iba", "IntelligentBug", {"paper_rules": False, "memory": False}),
    "iba-paper": ("rover_iba.planners.iba", "IntelligentBug", {"paper_rules": True}),
    # Last, so that the earlier planners keep their places (and figure colours).
    "distbug-paper": ("rover_iba.planners.distbug", "DistBug", {"paper_rule": True}),
}
PLANNER_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def make_planner(name: str, vehicle: VehicleLimits | None = None,
                 settings: PlannerSettings | None = None,
                 params: PlannerParams | None = None, setpoint_lifetime_s: float = 0.0) -> Planner:
    """Build a planner by its public name (see PLANNER_NAMES). ``setpoint_lifetime_s``: how long
    the autopilot runs a command on its own (ArduPilot Rover 3 s): every command is safe that long."""
    if name not in _REGISTRY:
        raise ConfigError("planner", "name", f"expected one of {', '.join(PLANNER_NAMES)}, got {name!r}")
    module, cls, kwargs = _REGISTRY[name]
    if params is None:
        params = PlannerParams.from_config(vehicle or VehicleLimits(), settings or PlannerSettings(),
                                           setpoint_lifetime_s)
    planner: Planner = getattr(importlib.import_module(module), cls)(params, **kwargs)
    return planner
