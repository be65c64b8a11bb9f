"""The ordered gates of one control tick, run as one pipeline.

Every gate ``observe``s every tick; then each in turn ``check``s it until one stops the rover or
ends the goal. What passing gates ask for is merged: the cleanest scan, a new goal, a fresh plan.
A new goal and a request to plan afresh are kept until a tick passes every gate (a new goal may
arrive while the data is stale), and a stop that voids the world memories (the pose jumped)
tells every gate that keeps one.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

from rover_iba.gates.tick import End, Gate, NewGoal, Pass, Stop, Tick, Verdict
from rover_iba.types import RangeScan


class Pipeline:
    def __init__(self, gates: Sequence[Gate]) -> None:
        self.gates = tuple(gates)
        self.goal: NewGoal | None = None   # a new goal from the orders, not yet acted on by the loop
        self.replan = False                # plan afresh at the next tick that passes
        self.stops: Counter[str] = Counter()   # ticks stopped, by reason

    def run(self, tick: Tick) -> Verdict:
        for gate in self.gates:
            gate.observe(tick)
        scan: RangeScan | None = None
        for gate in self.gates:
            verdict = gate.check(tick)
            if isinstance(verdict, Pass):
                scan = verdict.scan if verdict.scan is not None else scan
                self.replan |= verdict.replan
                if verdict.goal is not None:
                    self.goal = verdict.goal
                continue
            if isinstance(verdict, Stop):
                self.stops[verdict.reason] += 1
                self.replan |= verdict.replan
                if verdict.forget:
                    for g in self.gates:
                        forget = getattr(g, "forget", None)
                        if callable(forget):
                            forget()
            return verdict
        return Pass(scan=scan, replan=self.replan, goal=self.goal)

    def take_goal(self) -> NewGoal | None:
        goal, self.goal = self.goal, None
        return goal

    def planned(self) -> None:
        """The loop has planned afresh."""
        self.replan = False


__all__ = ["End", "Pass", "Pipeline", "Stop"]
