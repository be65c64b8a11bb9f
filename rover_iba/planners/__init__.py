"""Reactive, map-free Bug-family planners behind one ``reset``/``step`` interface.

Each planner sees only what a real rover has: its pose, the goal and the latest range readings
by bearing (:class:`rover_iba.types.Observation`), and returns a
:class:`rover_iba.types.VelocityCommand`. Planners are pure: no I/O, no wall clock, no global
random state.
"""

from __future__ import annotations

from rover_iba.planners.base import PLANNER_NAMES, Planner, make_planner

__all__ = ["PLANNER_NAMES", "Planner", "make_planner"]
