"""Setpoints that are safe to run until the autopilot's own timeout: the geometry.

ArduPilot Rover keeps executing the last GUIDED speed + turn-rate target for a fixed 3 s
(``Rover/mode_guided.cpp``; no parameter changes it), then brakes. A companion that freezes
(SIGSTOP, a starved Pi, a GC pause, a hung serial write) right after a setpoint has left the
rover driving that setpoint blind for those 3 s. So before a command goes out, the path it would
trace in ``lifetime_s`` (plus a little for the autopilot to notice) and the braking after it
must stay clear of everything the sensors show by the body radius plus the minimum margin; if
it does not, the command is slowed along the same curve (speed and turn rate scaled together,
so the planner's path is kept, only slower) until it does. Where no forward speed at all is
safe, the planner's turn rate is kept alone: a disc turning on the spot sweeps nothing.

Rule per command (speed v, turn rate w; curvature k = w / v held fixed):
``v * (lifetime_s + reaction_s) + v**2 / (2 * decel) <= free length along the arc``, where the
free length ends at the first point of the arc closer than ``radius + min_margin`` to a sensed
obstacle point (and closer than where the rover is now, so a rover already squeezing through a
doorway at the margin may still move along it). Obstacle points are every finite reading,
spread across its field of view (a wide sector is taken as an obstacle anywhere in its arc).
Cost: near obstacles the rover approaches at the speed this allows (about 0.2 m/s head-on at
the 1 m meet distance with 3 s and 1 m/s^2), never faster than before.

A car (``body`` given: its rectangle about the rear axle) is held to the same rule with its
rectangle in place of the disc, reversing (negative speed) included. It cannot turn on the spot,
so where no useful speed is safe its command is a stop, never a turn in place. And its steering
takes time to get where it is sent: the autopilot left alone may drive any curvature between
the last one asked and this one (``previous_curvature``), so each of those arcs (the two ends and
the middle) must be safe.
"""

from __future__ import annotations

import math

import numpy as np

from rover_iba.geometry import box_point_distance
from rover_iba.types import FloatArray, RangeScan

Body = tuple[float, float, float]   # a car's rectangle: front_m, rear_m, half_width_m from the pose point

SAMPLE_M = 0.05
SPREAD_RAD = math.radians(5.0)   # points across a wide field of view
MIN_USEFUL_MPS = 0.03            # slower than this: turn on the spot instead
SQUEEZE_TOLERANCE_M = 0.01


def obstacle_points(scan: RangeScan) -> FloatArray:
    """Sensed obstacle points in the body frame (x forward, y right), N x 2."""
    r = np.asarray(scan.range_m, dtype=np.float64)
    hit = np.isfinite(r)
    if not hit.any():
        return np.zeros((0, 2))
    bearing = np.asarray(scan.bearing_rad)[hit]
    fov = np.asarray(scan.fov_rad)[hit]
    rr = r[hit]
    k = np.maximum(1, np.ceil(fov / SPREAD_RAD)).astype(np.int64)
    kmax = int(k.max())
    frac = np.linspace(-0.5, 0.5, kmax) if kmax > 1 else np.zeros(1)
    a = bearing[:, None] + np.where(k[:, None] > 1, frac[None, :], 0.0) * fov[:, None]
    pts = np.stack((rr[:, None] * np.cos(a), rr[:, None] * np.sin(a)), axis=-1).reshape(-1, 2)
    return pts


def arc_samples(curvature_per_m: float, direction: float, length_m: float) -> tuple[FloatArray, FloatArray]:
    """Body-frame points (x, y) every SAMPLE_M along an arc from the rover (at most one turn)."""
    if abs(curvature_per_m) > 1e-9:
        length_m = min(length_m, math.tau / abs(curvature_per_m))
    s = np.linspace(0.0, length_m, max(2, math.ceil(length_m / SAMPLE_M) + 1))
    if abs(curvature_per_m) < 1e-9:
        return direction * s, np.zeros_like(s)
    k = curvature_per_m
    return direction * np.sin(k * s) / k, (1.0 - np.cos(k * s)) / k


def box_distances(points: FloatArray, x: FloatArray, y: FloatArray, yaw: FloatArray, body: Body) -> FloatArray:
    """Per pose (body-frame x, y, yaw of the rear axle): distance from the rectangle to the nearest point."""
    front, rear, half_width = body
    dx = points[None, :, 0] - x[:, None]
    dy = points[None, :, 1] - y[:, None]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    result: FloatArray = box_point_distance(dx * c + dy * s, -dx * s + dy * c, front, rear, half_width).min(axis=1)
    return result


def free_length_m(points: FloatArray, curvature_per_m: float, direction: float, length_m: float,
                  clearance_m: float, body: Body | None = None) -> float:
    """Arc length the body can travel before it comes closer than ``clearance_m`` to a point
    (and closer than it is now). With ``body`` the clearance is the rectangle's gap (the margin)."""
    if not len(points):
        return length_m
    x, y = arc_samples(curvature_per_m, direction, length_m)
    # the samples stop after one turn of a tight circle: what they span, not what was asked
    sampled_m = length_m if abs(curvature_per_m) < 1e-9 else min(length_m, math.tau / abs(curvature_per_m))
    if body is not None:
        s = np.linspace(0.0, sampled_m, len(x))
        reach = math.hypot(max(body[0], body[1]), body[2]) + clearance_m + float(s[-1])
        near = points[np.hypot(points[:, 0], points[:, 1]) <= reach]
        if not len(near):
            return length_m
        d = box_distances(near, x, y, direction * curvature_per_m * s, body)
    else:
        d = np.sqrt((x[:, None] - points[None, :, 0]) ** 2 + (y[:, None] - points[None, :, 1]) ** 2).min(axis=1)
    limit = min(clearance_m, float(d[0]) - SQUEEZE_TOLERANCE_M)
    bad = np.nonzero(d < limit)[0]
    if not len(bad):
        return length_m
    i = int(bad[0])
    return float(sampled_m * max(0, i - 1) / (len(d) - 1))


def safe_speed_mps(free_m: float, horizon_s: float, decel_mps2: float) -> float:
    """The largest v with ``v * horizon_s + v**2 / (2 decel) <= free_m``."""
    if free_m <= 0.0:
        return 0.0
    return decel_mps2 * (-horizon_s + math.sqrt(horizon_s * horizon_s + 2.0 * free_m / decel_mps2))


def bounded_speed(speed_mps: float, yaw_rate_radps: float, points_body: FloatArray, lifetime_s: float,
                  clearance_m: float, decel_mps2: float, reaction_s: float = 0.1,
                  data_age_s: float = 0.0, body: Body | None = None,
                  previous_curvature: float | None = None) -> tuple[float, float, bool]:
    """(speed, turn rate, limited): the command slowed along its own curve until running it for
    ``lifetime_s`` and braking stays ``clearance_m`` from every point; a turn on the spot when no
    useful speed is safe. Unchanged when already safe, or when it does not move. ``data_age_s``:
    how old the pose and ranges the points come from are; the rover has been moving meanwhile, so
    that time counts as if the command had already been running. ``body`` (a car: its rectangle,
    ``clearance_m`` then the margin) and ``previous_curvature``: see the module docstring."""
    v, w = speed_mps, yaw_rate_radps
    if lifetime_s <= 0.0 or abs(v) < 1e-6:
        return (0.0, 0.0, w != 0.0) if body is not None and abs(v) < 1e-6 else (v, w, False)
    horizon = lifetime_s + reaction_s + max(0.0, data_age_s)
    need = abs(v) * horizon + v * v / (2.0 * decel_mps2)
    curvature = w / v
    arcs = [curvature]
    if body is not None and previous_curvature is not None and abs(previous_curvature - curvature) > 1e-6:
        arcs += [previous_curvature, 0.5 * (previous_curvature + curvature)]
    free = min(free_length_m(points_body, k, math.copysign(1.0, v), need, clearance_m, body) for k in arcs)
    if free >= need - 1e-9:
        return v, w, False
    allowed = safe_speed_mps(free, horizon, decel_mps2)
    if allowed < MIN_USEFUL_MPS:
        return 0.0, (0.0 if body is not None else w), True
    v2 = math.copysign(allowed, v)
    return v2, curvature * v2, True
