"""The stale-data gate: a pose or a range source older than ``stale_s`` stops the rover until
it is fresh again (said once per episode, reported as a failsafe with the goal kept)."""

from __future__ import annotations

from rover_iba.gates.link import data_stale
from rover_iba.gates.tick import PASS, Announcer, Observer, Stop, Tick, Verdict
from rover_iba.mavlink.dialect import mavlink

ONCE = "stale"


class StaleGate(Observer):
    name = "stale"

    def __init__(self, stale_s: float, say: Announcer) -> None:
        self.stale_s, self.say = stale_s, say

    def check(self, tick: Tick) -> Verdict:
        what = data_stale(tick, self.stale_s)
        if what is None:
            self.say.forget(ONCE)
            return PASS
        if not self.say.said(ONCE):
            self.say.notify("failsafe", reason=f"stale {what}", goal_kept=True)
        self.say.say(f"stale {what}, stopped", mavlink.MAV_SEVERITY_WARNING, once=ONCE)
        return Stop(f"stale {what}")
