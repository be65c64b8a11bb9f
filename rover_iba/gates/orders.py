"""The orders gate: goals and commands from outside (``--serve``) come first, needing no fresh
data. A new goal replaces the current one at once; a withdrawn goal (``hold``) ends it."""

from __future__ import annotations

from rover_iba.gates.tick import PASS, Announcer, End, NewGoal, Observer, Pass, Tick, Verdict
from rover_iba.mavlink.dialect import mavlink
from rover_iba.orders import Orders


class OrdersGate(Observer):
    name = "orders"

    def __init__(self, orders: Orders, version: int, say: Announcer) -> None:
        self.orders, self.version, self.say = orders, version, say

    def check(self, tick: Tick) -> Verdict:
        orders = self.orders
        if orders.version == self.version:
            return PASS
        if orders.goal is None:
            return End(None, "goal withdrawn (hold)")
        goal = orders.goal
        self.version = orders.version
        p = goal.point
        self.say.say(f"new goal: driving to N{p.x_m:.1f} E{p.y_m:.1f}", mavlink.MAV_SEVERITY_INFO)
        return Pass(replan=True, goal=NewGoal(p, goal.id, orders.version))
