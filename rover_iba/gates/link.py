"""The link gate: nothing from the autopilot for ``link_timeout_s`` (a late tick is judged by the
link's age at the previous tick: the service's own stall is not the autopilot's silence) is a lost link: zero
velocity; still lost ``link_lost_exit_s`` later (or the transport closed), the goal ends (exit
4). Heard again, the tick goes on to the pilot gate (a mode changed meanwhile ends the goal) and
the stale gate, which holds the rover still until pose and ranges are fresh."""

from __future__ import annotations

from rover_iba.gates.tick import PASS, Announcer, End, Observer, Stop, Tick, Verdict
from rover_iba.mavlink.dialect import mavlink

LINK_LOST = 4   # Outcome.LINK_LOST
ONCE = "lost"


def data_stale(tick: Tick, stale_s: float) -> str | None:
    """"pose" or "ranges" when that input is older than ``stale_s`` (or missing), else None."""
    if tick.pose is None or tick.pose_age_s > stale_s:
        return "pose"
    if tick.ranges is None or tick.now_s - tick.ranges.oldest_t_s > stale_s:
        return "ranges"
    return None


class LinkGate(Observer):
    name = "link"

    def __init__(self, timeout_s: float, exit_after_s: float, stale_s: float, say: Announcer) -> None:
        self.timeout_s, self.exit_after_s, self.stale_s, self.say = timeout_s, exit_after_s, stale_s, say
        self.lost_since: float | None = None

    def check(self, tick: Tick) -> Verdict:
        if tick.link_closed or self._silent_s(tick) > self.timeout_s:
            self.lost_since = tick.now_s if self.lost_since is None else self.lost_since
            if not self.say.said(ONCE):
                self.say.notify("failsafe", reason="link to the autopilot lost", goal_kept=True)
            self.say.say("link to the autopilot lost", mavlink.MAV_SEVERITY_CRITICAL, once=ONCE)
            if tick.link_closed or tick.now_s - self.lost_since > self.exit_after_s:
                return End(LINK_LOST, f"no message from the autopilot for {tick.link_age_s:.1f} s")
            return Stop("link lost")
        # heard again: the pilot gate comes next (a mode changed during the loss must end the goal
        # at once), the stale gate keeps the rover still until pose and ranges are fresh
        if self.lost_since is not None and data_stale(tick, self.stale_s) is None:
            self.lost_since = None
            self.say.say("link to the autopilot back, fresh pose and ranges: driving on", mavlink.MAV_SEVERITY_INFO)
        if self.lost_since is None and self.say.said(ONCE):
            self.say.forget(ONCE)   # a new episode for the next loss, this goal's or a later one's
        return PASS

    def _silent_s(self, tick: Tick) -> float:
        """How long the autopilot has been silent, less the time this process was itself away.

        ``late_s`` is the time since the previous tick. After a stall (a tick more than
        ``stale_s`` late: SIGSTOP, a starved CPU) what arrived meanwhile may still wait in the
        socket (UDP datagrams keep their kernel arrival stamps; a serial or TCP stream is dated
        when it is read, and beyond a read batch the rest waits for the next turn of the loop),
        so the link can look as old as the stall: such a tick is judged by the link's age at the
        previous tick. The stall gate (over
        ``link_timeout_s`` late) or the stale gate (pose older than ``stale_s``) stops the rover
        for it; a dead link is found at the next tick, one tick later than it would have been
        (measured: the lossy-link test's service declared a false link loss after a stall on a
        loaded machine)."""
        if tick.late_s > self.stale_s:
            return tick.link_age_s - tick.late_s
        return tick.link_age_s
