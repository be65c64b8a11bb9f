"""How ArduPilot Rover steers a car toward a GUIDED turn-rate target, and how to ask it for an arc.

ArduPilot Rover, for a vehicle without skid steering (``Rover/mode.cpp``
calc_steering_from_turn_rate, ``libraries/APM_Control/AR_AttitudeControl.cpp``
get_steering_out_rate): the desired turn rate is slewed by ATC_STR_ACC_MAX (default 120 deg/s/s),
capped by ATC_STR_RAT_MAX (120 deg/s) and by the lateral-acceleration limit ATC_TURN_MAX_G
(0.6 g) at the forward speed, taken as at least 1 m/s (AR_ATTCONTROL_STEER_SPEED_MIN); the
steering output (-1..1 of the wheel lock) is a feed-forward ATC_STR_RAT_FF times that rate plus
a PID on the rate error. ``libraries/AR_Motors/AP_MotorsUGV.cpp`` reverses the steering when
backing up, so a turn-rate target keeps its sense of rotation in reverse. The car itself
(``libraries/SITL/SIM_Rover.cpp``) yaws only while it moves: a steering output o gives a turning
circle of ``2 R sin(lock) / sin(o lock)``, i.e. a yaw rate ``v sin(o lock) / (R sin(lock))``.

Measured on ArduPilot's own SITL car (``tests/fixtures/ardupilot-rover-car-steering.json``,
``sitl/rigs/record_car_steering.py``): no yaw at zero speed; at 0.44 m/s a target of 0.2 or
0.4 rad/s gave 46 % and 45 % of it in steady state, 1.0 rad/s gave the wheel lock (0.44 rad/s);
at 1.0 m/s, 0.5 rad/s gave 94 %. That is the feed-forward (0.75 in rover.parm) and the P term
(0.2) alone: the integrator did not close the gap in 8 s. :func:`autopilot_steering` reproduces it
for the bundled SITL and the benchmark; :func:`turn_rate_request` inverts it, so that the
planners' arcs (speed, turn rate the car should make) become the turn-rate field ArduPilot needs
to make them. With both gains 0 (a car whose autopilot tracks the rate exactly) the two are the
identity, capped at the wheel lock.
"""

from __future__ import annotations

import math
from dataclasses import replace

from rover_iba.config import VehicleLimits
from rover_iba.types import VelocityCommand

GRAVITY_MSS = 9.80665
TURN_MAX_G = 0.6                          # ATC_TURN_MAX_G default
STEER_SPEED_MIN_MPS = 1.0                 # AR_ATTCONTROL_STEER_SPEED_MIN
STEER_RATE_MAX_RADPS = math.radians(120.0)   # ATC_STR_RAT_MAX default
STEER_ACCEL_MAX_RADPS2 = math.radians(120.0)  # ATC_STR_ACC_MAX default


def lock_yaw_rate(vehicle: VehicleLimits, speed_mps: float) -> float:
    """The largest turn rate the car can make at this speed: |v| / R (none at rest)."""
    return abs(speed_mps) / vehicle.min_turn_radius_m if vehicle.min_turn_radius_m > 0 else 0.0


def yaw_rate_of_output(vehicle: VehicleLimits, output: float, speed_mps: float) -> float:
    """SIM_Rover.cpp: the car's yaw rate for a steering output (-1..1) at a speed; backing up,
    AP_MotorsUGV.cpp reverses the steering, so the output keeps its sense of rotation."""
    lock = vehicle.max_steer_rad
    o = max(-1.0, min(1.0, output))
    return abs(speed_mps) * math.sin(o * lock) / (vehicle.min_turn_radius_m * math.sin(lock))


def output_for_yaw_rate(vehicle: VehicleLimits, yaw_rate_radps: float, speed_mps: float) -> float:
    """The steering output that makes this yaw rate at this speed (the inverse, capped at lock)."""
    if abs(speed_mps) < 1e-6:
        return 0.0
    lock = vehicle.max_steer_rad
    s = yaw_rate_radps * vehicle.min_turn_radius_m * math.sin(lock) / abs(speed_mps)
    return math.asin(max(-1.0, min(1.0, s))) / lock


def _gains(vehicle: VehicleLimits) -> tuple[float, float]:
    return vehicle.steer_rate_ff, vehicle.steer_rate_p


def limited_target(target_radps: float, previous_radps: float, speed_mps: float, dt_s: float) -> float:
    """AR_AttitudeControl's limits on the desired turn rate: slew, ATC_STR_RAT_MAX, ATC_TURN_MAX_G."""
    step = STEER_ACCEL_MAX_RADPS2 * dt_s
    r = max(previous_radps - step, min(previous_radps + step, target_radps))
    r = max(-STEER_RATE_MAX_RADPS, min(STEER_RATE_MAX_RADPS, r))
    g_max = max(TURN_MAX_G * GRAVITY_MSS / max(abs(speed_mps), STEER_SPEED_MIN_MPS), math.radians(1.0))
    return max(-g_max, min(g_max, r))


def autopilot_steering(vehicle: VehicleLimits, desired_radps: float, yaw_rate_radps: float,
                       speed_mps: float) -> float:
    """The steering output (-1..1) ArduPilot gives for a (limited) desired turn rate, the car
    turning at ``yaw_rate_radps`` now. With no gains configured: the output that makes the rate."""
    ff, p = _gains(vehicle)
    if ff <= 0.0 and p <= 0.0:
        return output_for_yaw_rate(vehicle, desired_radps, speed_mps if abs(speed_mps) > 1e-3 else 1e-3)
    return max(-1.0, min(1.0, ff * desired_radps + p * (desired_radps - yaw_rate_radps)))


def turn_rate_request(vehicle: VehicleLimits, speed_mps: float, yaw_rate_radps: float) -> float:
    """The turn-rate target to send so that, at steady state and this speed, ArduPilot's car
    turns at ``yaw_rate_radps`` (capped at the wheel lock). Skid steering: unchanged."""
    if not vehicle.is_car:
        return yaw_rate_radps
    if abs(speed_mps) < 1e-6:
        return 0.0                      # a car cannot turn at rest: ask for nothing it cannot do
    cap = lock_yaw_rate(vehicle, speed_mps)
    want = max(-cap, min(cap, yaw_rate_radps))
    ff, p = _gains(vehicle)
    if ff <= 0.0 and p <= 0.0:
        return want
    o = output_for_yaw_rate(vehicle, want, speed_mps)
    return (o + p * want) / (ff + p)


def wire_command(vehicle: VehicleLimits, command: VelocityCommand) -> VelocityCommand:
    """The command as it goes out in SET_POSITION_TARGET_LOCAL_NED (type_mask 1479): for a car,
    the turn-rate field that makes the command's arc (:func:`turn_rate_request`)."""
    if not vehicle.is_car:
        return command
    return replace(command, yaw_rate_radps=turn_rate_request(vehicle, command.speed_mps, command.yaw_rate_radps))
