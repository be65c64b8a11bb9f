"""One benchmark episode: a planner and the simulated rover in lockstep, far faster than real time.

The loop is the same one the service runs, minus MAVLink: sense (ray cast), plan (one
``step``), act (one kinematics step of 1/control_rate_hz). Outcome is ``reached`` or
``unreachable`` when the planner says so, ``collision`` when the body touches a solid, and
``timeout`` when the time limit passes first.

Clearance is the gap between the body and the nearest solid (centre distance minus the rover's
radius; for a car, its rectangle's gap), sampled once per control step at the rover's true pose
(the one the planner saw, unless a heading error is asked for), so its distribution is weighted
by time: a rover that waits beside a wall counts there for as long as it waits. The samples cost
nothing extra to take: the kinematics measures the clearance of every pose it reaches (it has
to, to detect contact), and the runner only keeps the last one of each step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from rover_iba.bench.sweep import ParamValue, planner_params
from rover_iba.car_steering import turn_rate_request
from rover_iba.config import RoverConfig
from rover_iba.gates.lifetime import LifetimeGate
from rover_iba.kinematics import VehicleState, body_gap, car_body, step_vehicle
from rover_iba.planners import make_planner
from rover_iba.sensing import RangeSimulator
from rover_iba.types import Observation, PlanStatus, Pose2D, wrap_angle
from rover_iba.vanish import VanishGuard
from rover_iba.world import World

TRAJECTORY_HEADER = ("t_s", "x_m", "y_m", "yaw_rad", "speed_mps", "mode", "dist_to_goal_m",
                     "clearance_m")


@dataclass(frozen=True)
class TrajectoryRow:
    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    mode: str
    dist_to_goal_m: float
    clearance_m: float = math.nan   # body to the nearest solid; NaN in files written before it


@dataclass(frozen=True)
class EpisodeResult:
    world: str
    algorithm: str
    sensors: str
    outcome: str                 # reached | unreachable | collision | timeout
    path_length_m: float
    time_s: float
    straight_line_m: float
    min_clearance_m: float       # smallest gap between body and any solid, over the steps
    clearance_p5_m: float        # 5th percentile of that gap over the steps
    clearance_median_m: float    # its median
    steps: int
    planner_step_ms_p50: float
    planner_step_ms_p99: float
    wall_time_s: float
    note: str = ""
    trajectory: tuple[TrajectoryRow, ...] = field(default=(), repr=False)


def default_time_limit_s(world: World, config: RoverConfig) -> float:
    """Generous: ten straight-line traversals plus two minutes, at least five minutes."""
    return max(300.0, 10.0 * world.straight_line_m / config.vehicle.max_speed_mps + 120.0)


def believed_pose(true: Pose2D, heading_error_rad: float) -> Pose2D:
    """The pose as the service would know it with a yaw error (the truth itself when there is none)."""
    if heading_error_rad == 0.0:
        return true
    return Pose2D(true.x_m, true.y_m, wrap_angle(true.yaw_rad + heading_error_rad))


def run_episode(world: World, algorithm: str, config: RoverConfig, seed: int = 0,
                time_limit_s: float | None = None, record: bool = True,
                params: Mapping[str, ParamValue] | None = None,
                heading_error_rad: float = 0.0) -> EpisodeResult:
    """One episode; ``params`` overrides planner parameters (a sweep point, rover_iba.bench.sweep).
    ``heading_error_rad`` is a compass or EKF yaw error, believed minus true: the planner and the
    service's gates get the pose (the start included) with its yaw turned by this much, while the
    sensors and the wheels keep the truth, as on an autopilot. A planner that holds its believed
    heading on the goal then drives ``-heading_error_rad`` off it (genuine ArduPilot's SITL drove
    its first 5 m 1.5-2.1 deg off the heading the service steered, docs/ardupilot.md)."""
    limits = config.vehicle
    dt = 1.0 / config.planner.control_rate_hz
    limit_s = time_limit_s if time_limit_s is not None else default_time_limit_s(world, config)
    rng = np.random.default_rng(seed)
    sensors = RangeSimulator(config.sensors)
    solids = world.solids
    planner = make_planner(algorithm, params=planner_params(config, params or {}))
    planner.reset(believed_pose(world.start, heading_error_rad), world.goal)
    # the service's gates that shape what the planner sees and what it may command (rover_iba/gates/)
    vanish = VanishGuard() if config.service.hold_vanished else None
    lifetime = LifetimeGate(config.service.offline_lifetime_s, limits.radius_m, config.planner.min_margin_m,
                            limits.max_decel_mps2, body=car_body(limits))
    state = VehicleState(world.start, clearance_m=solids.clearance(world.start.x_m, world.start.y_m))
    if limits.is_car:   # a car's kinematics measure the body's gap, not the centre's distance
        state = VehicleState(world.start, clearance_m=body_gap(limits, solids, world.start.x_m, world.start.y_m,
                                                               world.start.yaw_rad))
    t = 0.0
    path = 0.0
    assert state.clearance_m is not None
    clear = state.clearance_m - (0.0 if limits.is_car else limits.radius_m)
    clearances = [clear]  # one per step, for the percentiles
    rows: list[TrajectoryRow] = []
    step_ns: list[int] = []
    outcome = "timeout"
    note = ""
    wall0 = time.perf_counter()
    mode = ""
    while True:
        scan = sensors.scan(solids, state.pose, rng)
        believed = believed_pose(state.pose, heading_error_rad)
        if vanish is not None:
            scan, _ = vanish.filter(believed, scan)
        obs = Observation(t, believed, scan)
        t0 = time.perf_counter_ns()
        cmd = planner.step(obs)
        step_ns.append(time.perf_counter_ns() - t0)
        cmd = lifetime.bound(cmd, scan)
        mode = cmd.mode
        if record:
            rows.append(TrajectoryRow(t, state.pose.x_m, state.pose.y_m, state.pose.yaw_rad,
                                      state.speed_mps, mode, state.pose.point.distance_to(world.goal),
                                      clear))
        if cmd.status is PlanStatus.REACHED:
            outcome, note = "reached", cmd.note
            break
        if cmd.status is PlanStatus.UNREACHABLE:
            outcome, note = "unreachable", cmd.note
            break
        if t >= limit_s:
            break
        # what goes out on the wire: for a car, the turn-rate target ArduPilot needs for the arc
        nxt = step_vehicle(state, cmd.speed_mps, turn_rate_request(limits, cmd.speed_mps, cmd.yaw_rate_radps),
                           dt, limits, solids)
        path += math.hypot(nxt.pose.x_m - state.pose.x_m, nxt.pose.y_m - state.pose.y_m)
        state = nxt
        t += dt
        if state.collided:
            outcome, note = "collision", f"body touched a solid at ({state.pose.x_m:.2f}, {state.pose.y_m:.2f})"
            clearances.append(0.0)
            if record:
                rows.append(TrajectoryRow(t, state.pose.x_m, state.pose.y_m, state.pose.yaw_rad,
                                          0.0, "collision", state.pose.point.distance_to(world.goal),
                                          0.0))
            break
        if state.clearance_m is not None:  # the kinematics measured it on the way (no second query)
            clear = state.clearance_m - (0.0 if limits.is_car else limits.radius_m)
        clearances.append(clear)
    ms = np.array(step_ns, dtype=np.float64) / 1e6
    gaps = np.maximum(np.array(clearances, dtype=np.float64), 0.0)
    # Sample values, never interpolated: a world with nothing in it has infinite clearance,
    # and inf - inf has no value.
    p5, median = np.percentile(gaps, (5.0, 50.0), method="lower")
    return EpisodeResult(
        world=world.name, algorithm=algorithm, sensors=config.sensors.name, outcome=outcome,
        path_length_m=path, time_s=t, straight_line_m=world.straight_line_m,
        min_clearance_m=float(gaps.min()), clearance_p5_m=float(p5),
        clearance_median_m=float(median), steps=len(step_ns),
        planner_step_ms_p50=float(np.percentile(ms, 50)), planner_step_ms_p99=float(np.percentile(ms, 99)),
        wall_time_s=time.perf_counter() - wall0, note=note, trajectory=tuple(rows))
