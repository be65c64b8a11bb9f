"""What the operator has asked of a serving rover: the current goal, paused or not. Pure.

In ``--serve`` mode goals and commands arrive from outside (the MQTT bridge) while the control
loop runs; both sides meet here. The bridge writes, the loop reads once a tick. ``version``
changes whenever the goal does (a new goal, or none after ``hold``), so the loop can tell "the
same goal, paused" from "a different goal" without comparing points.

Commands (docs/mqtt.md):

* ``stop``   zero velocity, stay in GUIDED, keep the goal (paused).
* ``resume`` drive on to the kept goal; refused when there is none.
* ``hold``   zero velocity, drop the goal, switch the autopilot to HOLD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rover_iba.geometry import point_in_polygon
from rover_iba.types import Point2D


@dataclass(frozen=True)
class Goal:
    id: str
    point: Point2D


@dataclass(frozen=True)
class Geofence:
    """Where goals may lie, in local NED metres: within ``radius_m`` of ``centre`` and, when a
    polygon is given, inside it too. By default 500 m around the origin (home)."""

    radius_m: float = 500.0
    centre_n_m: float = 0.0
    centre_e_m: float = 0.0
    polygon: tuple[tuple[float, float], ...] = ()

    def refuses(self, north_m: float, east_m: float) -> str | None:
        d = math.hypot(north_m - self.centre_n_m, east_m - self.centre_e_m)
        if d > self.radius_m:
            return f"outside the geofence: {d:.0f} m from its centre, limit {self.radius_m:g} m"
        if self.polygon and not point_in_polygon(north_m, east_m, np.array(self.polygon, dtype=float)):
            return "outside the geofence polygon"
        return None


class Orders:
    def __init__(self) -> None:
        self.goal: Goal | None = None
        self.paused = False
        self.version = 0
        self.hold_requested = False   # set by ``hold``; the loop clears it once HOLD is asked for

    def set_goal(self, goal: Goal) -> None:
        """A new goal replaces the current one and un-pauses (sending a goal means 'go there')."""
        self.goal = goal
        self.paused = False
        self.hold_requested = False
        self.version += 1

    def drop(self) -> None:
        """Forget the goal (reached, unreachable, abandoned); nothing else changes."""
        if self.goal is not None:
            self.goal = None
            self.paused = False
            self.version += 1

    def command(self, command: str) -> str | None:
        """Apply ``stop``/``resume``/``hold``; the reason when refused, else None."""
        if command == "stop":
            self.paused = self.goal is not None
            return None
        if command == "resume":
            if self.goal is None:
                return "no goal to resume"
            self.paused = False
            return None
        if command == "hold":
            self.drop()
            self.hold_requested = True
            return None
        return f"unknown command {command!r}"
