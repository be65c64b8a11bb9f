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
``v * (lifetime_s + reaction_s) + v**2 / (2 * decel) <= free length along the path``, the path
being ``v * (lifetime_s + reaction_s)`` along the arc and then the braking distance straight on
along the arc's end tangent: ArduPilot Rover brakes with no turn ("do not turn while slowing
down", ``Mode::stop_vehicle`` in Rover/mode.cpp). Where the command turns, the speed that meets
the rule is found by bisection (the braking line starts where the speed puts the arc's end).
The free length ends at the first point of the path closer than ``radius + min_margin`` to a sensed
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
SPEED_SEARCH_STEPS = 10        # bisection steps: the speed to within 1/1024 of the command's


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


def box_distances(points: FloatArray, x: FloatArray, y: FloatArray, yaw: FloatArray, body: Body) -> FloatArray:
    """Per pose (body-frame x, y, yaw of the rear axle): distance from the rectangle to the nearest point."""
    front, rear, half_width = body
    dx = points[None, :, 0] - x[:, None]
    dy = points[None, :, 1] - y[:, None]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    result: FloatArray = box_point_distance(dx * c + dy * s, -dx * s + dy * c, front, rear, half_width).min(axis=1)
    return result


def path_samples(curvature_per_m: float, direction: float, arc_m: float,
                 straight_m: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Body-frame poses (x, y, yaw) every SAMPLE_M along the path a command traces when the
    autopilot is left alone with it: ``arc_m`` along its arc, then ``straight_m`` straight on along
    the arc's end tangent (ArduPilot Rover brakes with no turn: ``Mode::stop_vehicle``, "do not
    turn while slowing down"), with the distance along the path of each. The arc is sampled for
    at most one turn (past that it retraces itself); the straight part starts from the true end."""
    k = curvature_per_m
    turn = abs(k) > 1e-9
    drawn = min(arc_m, math.tau / abs(k)) if turn else arc_m
    s = np.linspace(0.0, drawn, max(2, math.ceil(drawn / SAMPLE_M) + 1))
    if turn:
        x, y, yaw = direction * np.sin(k * s) / k, (1.0 - np.cos(k * s)) / k, direction * k * s
        end_yaw = direction * k * arc_m
        ex, ey = direction * math.sin(k * arc_m) / k, (1.0 - math.cos(k * arc_m)) / k
    else:
        x, y, yaw = direction * s, np.zeros_like(s), np.zeros_like(s)
        end_yaw, ex, ey = 0.0, direction * arc_m, 0.0
    if straight_m <= 0.0:
        return x, y, yaw, s
    t = np.linspace(0.0, straight_m, max(2, math.ceil(straight_m / SAMPLE_M) + 1))[1:]
    heading = end_yaw + (0.0 if direction > 0 else math.pi)   # the way the rover moves
    return (np.concatenate((x, ex + t * math.cos(heading))), np.concatenate((y, ey + t * math.sin(heading))),
            np.concatenate((yaw, np.full_like(t, end_yaw))), np.concatenate((s, arc_m + t)))


def free_length_m(points: FloatArray, curvature_per_m: float, direction: float, length_m: float,
                  clearance_m: float, body: Body | None = None, straight_m: float = 0.0) -> float:
    """Path length the body can travel (``length_m`` on the arc, then ``straight_m`` straight on,
    see :func:`path_samples`) before it comes closer than ``clearance_m`` to a point (and closer
    than it is now). With ``body`` the clearance is the rectangle's gap (the margin)."""
    total = length_m + straight_m
    if not len(points):
        return total
    x, y, yaw, s = path_samples(curvature_per_m, direction, length_m, straight_m)
    if body is not None:
        reach = math.hypot(max(body[0], body[1]), body[2]) + clearance_m + float(np.hypot(x, y).max())
        near = points[np.hypot(points[:, 0], points[:, 1]) <= reach]
        if not len(near):
            return total
        d = box_distances(near, x, y, yaw, body)
    else:
        d = np.sqrt((x[:, None] - points[None, :, 0]) ** 2 + (y[:, None] - points[None, :, 1]) ** 2).min(axis=1)
    limit = min(clearance_m, float(d[0]) - SQUEEZE_TOLERANCE_M)
    bad = np.nonzero(d < limit)[0]
    if not len(bad):
        return total
    return float(s[max(0, int(bad[0]) - 1)])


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
    curvature = w / v
    arcs = [curvature]
    if body is not None and previous_curvature is not None and abs(previous_curvature - curvature) > 1e-6:
        arcs += [previous_curvature, 0.5 * (previous_curvature + curvature)]
    direction = math.copysign(1.0, v)

    def clear(speed: float) -> bool:
        run, brake = speed * horizon, speed * speed / (2.0 * decel_mps2)
        return all(free_length_m(points_body, k, direction, run, clearance_m, body, brake) >= run + brake - 1e-9
                   for k in arcs)

    if clear(abs(v)):
        return v, w, False
    if all(abs(k) < 1e-9 for k in arcs):   # straight: the free length does not depend on the speed
        free = free_length_m(points_body, 0.0, direction, abs(v) * horizon + v * v / (2.0 * decel_mps2),
                             clearance_m, body)
        allowed = safe_speed_mps(free, horizon, decel_mps2)
    else:   # the braking line leaves the arc where the speed puts its end: search the speed
        lo, hi = 0.0, abs(v)
        for _ in range(SPEED_SEARCH_STEPS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if clear(mid) else (lo, mid)
        allowed = lo
    if allowed < MIN_USEFUL_MPS:
        return 0.0, (0.0 if body is not None else w), True
    v2 = math.copysign(allowed, v)
    return v2, curvature * v2, True
