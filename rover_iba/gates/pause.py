"""The pause gate: the operator's ``stop`` holds the rover still (the goal kept); ``resume``
plans afresh from wherever it stopped."""

from __future__ import annotations

from rover_iba.gates.tick import PASS, Announcer, Observer, Pass, Stop, Tick, Verdict
from rover_iba.mavlink.dialect import mavlink
from rover_iba.orders import Orders


class PauseGate(Observer):
    name = "pause"

    def __init__(self, orders: Orders, say: Announcer) -> None:
        self.orders, self.say = orders, say
        self.paused = False

    def check(self, tick: Tick) -> Verdict:
        if self.orders.paused:
            if not self.paused:
                self.paused = True
                self.say.say("stopped by the operator", mavlink.MAV_SEVERITY_INFO)
            return Stop("paused")
        if self.paused:
            self.paused = False
            self.say.say("resumed", mavlink.MAV_SEVERITY_INFO)
            return Pass(replan=True)
        return PASS
