"""The pose gate (``rover_iba.sanity.PoseCheck``): a pose farther from the last than the rover
could have driven is a jump (EKF or GPS glitch): stop for the tick, then believe the new pose
and plan afresh, forgetting what was seen from the old one. A position that does not change at
all while the rover is told to move is frozen: stop until it changes."""

from __future__ import annotations

from rover_iba.gates.tick import PASS, Announcer, Observer, Stop, Tick, Verdict
from rover_iba.mavlink.dialect import mavlink
from rover_iba.sanity import PoseCheck

ONCE = "frozen"


class PoseGate(Observer):
    name = "pose"

    def __init__(self, check: PoseCheck, say: Announcer) -> None:
        self.pose_check, self.say = check, say
        self.jumps = 0
        self.frozen_ticks = 0

    def check(self, tick: Tick) -> Verdict:
        assert tick.pose is not None   # the stale gate runs first
        verdict = self.pose_check.check(tick.now_s, tick.pose, tick.commanded_mps)
        if verdict is None:
            self.say.forget(ONCE)
            return PASS
        if verdict == "jump":
            self.jumps += 1
            self.say.notify("failsafe", reason="pose jumped", goal_kept=True)
            self.say.say("pose jumped: stopped, re-planning from the new one", mavlink.MAV_SEVERITY_WARNING)
            return Stop("pose jumped", replan=True, forget=True)
        self.frozen_ticks += 1
        if not self.say.said(ONCE):
            self.say.notify("failsafe", reason="pose frozen while driving", goal_kept=True)
        self.say.say("position not changing while driving: stopped", mavlink.MAV_SEVERITY_WARNING, once=ONCE)
        return Stop("position frozen")
