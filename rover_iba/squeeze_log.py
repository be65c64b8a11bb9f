"""Saying where the rover keeps less than its preferred margin (issue 11, section 4).

The boundary follower keeps ``follow_margin_m`` from what it follows and drops to
``min_margin_m`` only where what it sees on both sides leaves less than the preferred one (a
doorway, dense clutter; a wall met nose-on, a U's inner corner): ``VelocityCommand.squeezing``.
Most squeezes are a few steps long where the rover meets a wall or turns a corner (iba, lidar72,
on narrow-doorway, paper, u-trap and rooms here, 2026-12-24: 22 squeezes of 1 to 63 steps at
10 Hz, 14 of them under a second), so one is said once it has lasted ``SAY_AFTER_S``, and its
end with how long it lasted and the nearest range seen meanwhile. Pure: the service logs what
it returns.
"""

from __future__ import annotations

import math

from rover_iba.types import Pose2D

SAY_AFTER_S = 1.0


class SqueezeLog:
    """One goal's squeezes, step by step: where one has lasted SAY_AFTER_S, and where it ended."""

    def __init__(self, follow_margin_m: float, min_margin_m: float) -> None:
        self.follow_margin_m, self.min_margin_m = follow_margin_m, min_margin_m
        self.reset()

    def reset(self) -> None:
        self._since_s: float | None = None
        self._said = False
        self._nearest_m = math.inf

    def update(self, now_s: float, squeezing: bool, pose: Pose2D, nearest_m: float | None) -> str | None:
        """One control step: the line to log, if any."""
        if not squeezing:
            line = None
            if self._said and self._since_s is not None:
                near = "" if not math.isfinite(self._nearest_m) else f", nearest range {self._nearest_m:.2f} m"
                line = (f"past the gap at N{pose.x_m:.1f} E{pose.y_m:.1f} after {now_s - self._since_s:.1f} s"
                        f"{near}: keeping the follow margin ({self.follow_margin_m:.2f} m) again")
            self.reset()
            return line
        if nearest_m is not None and math.isfinite(nearest_m):
            self._nearest_m = min(self._nearest_m, nearest_m)
        if self._since_s is None:
            self._since_s = now_s
        if self._said or now_s - self._since_s < SAY_AFTER_S:
            return None
        self._said = True
        return (f"squeezing at N{pose.x_m:.1f} E{pose.y_m:.1f}: less than the follow margin"
                f" ({self.follow_margin_m:.2f} m) free on both sides, keeping at least {self.min_margin_m:.2f} m")
