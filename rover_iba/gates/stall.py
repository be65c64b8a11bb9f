"""The stall gate: a tick that comes more than ``link_timeout_s`` late means this process was
stopped or starved (SIGSTOP, a starved Pi, a long GC pause). Whatever waits in the socket is old;
a UDP datagram keeps its kernel arrival stamp, but a serial or TCP stream is dated when it is
read and would look fresh, so the rover stays stopped until a pose the autopilot
stamped after the stall began has arrived, and every range source after that pose."""

from __future__ import annotations

from rover_iba.gates.tick import PASS, Announcer, Stop, Tick, Verdict
from rover_iba.mavlink.dialect import mavlink


class StallGate:
    name = "stall"

    def __init__(self, late_s: float, stale_s: float, say: Announcer) -> None:
        self.late_limit_s, self.stale_s, self.say = late_s, stale_s, say
        self.fresh_after_ms: int | None = None
        self.ranges_after_t: float | None = None
        self.stalls = 0

    def observe(self, tick: Tick) -> None:
        if tick.late_s > self.late_limit_s:
            self.fresh_after_ms = tick.latest_boot_ms + int((tick.late_s - self.stale_s) * 1000)
            self.ranges_after_t = None
            self.stalls += 1
            self.say.notify("failsafe", reason=f"service stalled {tick.late_s:.1f} s", goal_kept=True)
            self.say.say(f"service stalled for {tick.late_s:.1f} s: stopped until fresh data",
                         mavlink.MAV_SEVERITY_WARNING)

    def check(self, tick: Tick) -> Verdict:
        if self.fresh_after_ms is None:
            return PASS
        if tick.pose_boot_ms is None or tick.pose_boot_ms < self.fresh_after_ms:
            return Stop("service stalled")
        # the ranges too: every source heard again after that fresh pose (the link is FIFO)
        self.ranges_after_t = tick.pose_t_s if self.ranges_after_t is None else self.ranges_after_t
        if tick.ranges is None or tick.ranges.oldest_t_s <= self.ranges_after_t:
            return Stop("service stalled")
        self.fresh_after_ms = self.ranges_after_t = None
        self.say.say("fresh data after the stall: driving on", mavlink.MAV_SEVERITY_INFO)
        return PASS
