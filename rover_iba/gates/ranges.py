"""The range-validity gate: the scan the planner gets is the most cautious honest reading.

* A reading that jumped from an obstacle to "nothing in range" while the obstacle cannot have
  left its cone is held at the obstacle (:class:`rover_iba.vanish.VanishGuard`): on ArduPilot's
  proximity re-stream "no data" looks exactly like "nothing there". On by default
  (``[safety] hold_vanished``).
* The opt-in range guard (``[safety] range_memory_s``, :class:`rover_iba.sanity.RangeGuard`).
* Invalid readings (NaN) are unknown to every planner, never free; when more than 10 % of them
  stay invalid for two seconds the gate says so once.
This gate never stops the rover: what is unknown, the planner will not drive into.
"""

from __future__ import annotations

import numpy as np

from rover_iba.gates.tick import PASS, Announcer, Observer, Pass, Tick, Verdict
from rover_iba.mavlink.dialect import mavlink
from rover_iba.sanity import RangeGuard
from rover_iba.vanish import VanishGuard

INVALID_FRACTION = 0.1
INVALID_TICKS = 20   # two seconds at 10 Hz


class RangeGate(Observer):
    name = "ranges"

    def __init__(self, say: Announcer, guard: RangeGuard | None = None, vanish: VanishGuard | None = None) -> None:
        self.say, self.guard, self.vanish = say, guard, vanish
        self.invalid_ticks = 0
        self.guarded_beams = 0
        self.held_beams = 0

    def forget(self) -> None:
        """The pose jumped: world-frame memories are void."""
        if self.guard is not None:
            self.guard.clear()
        if self.vanish is not None:
            self.vanish.clear()

    def check(self, tick: Tick) -> Verdict:
        assert tick.ranges is not None and tick.pose is not None   # the stale gate runs first
        given = scan = tick.ranges.scan
        invalid = float(np.isnan(scan.range_m).mean()) if len(scan) else 0.0
        self.invalid_ticks = self.invalid_ticks + 1 if invalid > INVALID_FRACTION else 0
        if self.invalid_ticks >= INVALID_TICKS:
            self.say.say(f"{invalid:.0%} of the range readings invalid: treated as unknown",
                         mavlink.MAV_SEVERITY_WARNING, once="invalid")
        if self.vanish is not None:
            scan, held = self.vanish.filter(tick.pose, scan)
            if held:
                self.held_beams += held
                self.say.say("a range reading jumped from an obstacle to nothing while the obstacle is still in "
                             "its view: kept at the obstacle (no data looks like free space)",
                             mavlink.MAV_SEVERITY_WARNING, once="vanish")
        if self.guard is not None:
            scan, overridden = self.guard.filter(tick.now_s, tick.pose, scan)
            if overridden:
                self.guarded_beams += overridden
                self.say.say("range guard: a sensor reads farther than what was just seen there; "
                             "planning with the nearer", mavlink.MAV_SEVERITY_WARNING, once="guard")
        return PASS if scan is given else Pass(scan=scan)
