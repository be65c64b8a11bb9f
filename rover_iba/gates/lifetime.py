"""The command-lifetime gate: the last check before a setpoint goes out.

The planners already choose speeds that are safe to run until the autopilot's own timeout
(``rover_iba/setpoint_safety.py``: ArduPilot Rover keeps a GUIDED speed + turn-rate target for a
fixed 3 s, PX4 an offboard setpoint for ``COM_OF_LOSS_T`` and its failsafe's reaction;
``Autopilot.setpoint_lifetime_s``); this gate enforces it again on the raw scan the service has (a wide sector taken as
an obstacle anywhere in its arc), whatever the planner, so no setpoint leaves that could carry a
frozen companion's rover into something it has seen. A car's commands are checked with its
rectangle, along every curvature its steering may be at (setpoint_safety.py).
"""

from __future__ import annotations

from rover_iba.setpoint_safety import Body, bounded_speed, obstacle_points
from rover_iba.types import PlanStatus, RangeScan, VelocityCommand


class LifetimeGate:
    """Bounds each command the planner gives (see the module docstring). ``lifetime_s`` 0: off."""

    name = "command lifetime"

    def __init__(self, lifetime_s: float, radius_m: float, min_margin_m: float, decel_mps2: float,
                 reaction_s: float = 0.1, body: Body | None = None) -> None:
        self.lifetime_s, self.radius_m, self.min_margin_m = lifetime_s, radius_m, min_margin_m
        self.decel_mps2, self.reaction_s = decel_mps2, reaction_s
        self.body = body      # a car's rectangle (front, rear, half width from the rear axle); None: the disc
        self.limited = 0      # commands slowed, in all
        self.pivoted = 0      # commands turned into a turn on the spot (a car's: into a stop)
        self._curvature: float | None = None   # a car's last curvature sent (its steering may still be there)

    def bound(self, command: VelocityCommand, scan: RangeScan, data_age_s: float = 0.0) -> VelocityCommand:
        """``command`` slowed until it is safe to run to the timeout; ``data_age_s`` is how old
        the pose and scan it was planned from are (see ``bounded_speed``)."""
        if command.status is not PlanStatus.RUNNING:
            return command
        clearance = self.min_margin_m if self.body is not None else self.radius_m + self.min_margin_m
        v, w, limited = bounded_speed(command.speed_mps, command.yaw_rate_radps, obstacle_points(scan),
                                      self.lifetime_s, clearance, self.decel_mps2,
                                      self.reaction_s, data_age_s, body=self.body, previous_curvature=self._curvature)
        if self.body is not None and abs(v) > 1e-6:
            self._curvature = w / v
        if not limited:
            return command
        self.limited += 1
        self.pivoted += v == 0.0
        return VelocityCommand(v, w, command.status, command.mode, command.note)
