"""What the broker says about every rover, fed one message at a time, as the map shows it. Pure.

:meth:`FleetModel.feed` takes a topic, a payload and the server's wall clock and returns the
updates to push to the pages (or none, with the drop counted by reason): a bad topic, a vehicle
id that is not one, an unknown kind, a payload over its size, not JSON, or not the expected
shape. Besides the latest state, scan and online flag of each rover it keeps a trail (one
point per half second of wall time at most, for ``trail_s``), the last events, and the status
the page shows as a colour and a label: what the planner is doing and, when stopped, why.
"""

from __future__ import annotations

import json
import math
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

from rover_iba.mqtt.operator import Ack, parse_ack
from rover_iba.mqtt.protocol import ROOT, VEHICLE_ID, load_object
from rover_iba.web.sanitize import Unreadable, clean_event, clean_online, clean_scan, clean_state

MAX_BYTES = {"state": 4096, "scan": 4096, "event": 2048, "ack": 1024, "online": 16}
EVENTS_KEPT = 20
MAX_ROVERS = 256
TRAIL_MIN_GAP_S = 0.5       # wall seconds between trail points at most
TRAIL_STILL_GAP_S = 5.0     # a rover that does not move still gets a point this often
TRAIL_MIN_MOVE_M = 0.05
LEAVING_SHOW_S = 3.0        # how long "leaving the obstacle" shows after a follow ends
FAILSAFE_SHOW_S = 3.0       # a failsafe that kept the goal shows this long after it came
PARKED = ("HOLD", "GUIDED")


@dataclass
class Rover:
    id: str
    online: bool | None = None
    state: dict[str, Any] | None = None
    scan: dict[str, Any] | None = None
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    trail: deque[list[Any]] = field(default_factory=deque)   # [wall s, x_m, y_m, lat_deg, lon_deg]
    heard_s: float = -math.inf
    status: tuple[str, str] = ("unknown", "no state yet")
    followed: str | None = None      # the side of the follow that ended
    left_follow_s: float = -math.inf
    failsafe_s: float = -math.inf

    def view(self) -> dict[str, Any]:
        """Everything a page opening now needs about this rover."""
        return {"id": self.id, "on": self.online, "s": self.state, "sc": self.scan, "st": list(self.status),
                "evs": list(self.events), "tr": list(self.trail), "rx": _finite_or_none(self.heard_s)}


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


FOLLOW_LABELS = {"follow_left": "following left (obstacle on its right)",
                 "follow_right": "following right (obstacle on its left)"}


def rover_status(r: Rover, now_s: float) -> tuple[str, str]:
    """The map's colour key and label for a rover: what it does, and when stopped, why."""
    s = r.state
    if r.online is False:
        return "offline", "offline"
    if s is None:
        return "unknown", "no state yet"
    if s["link_ok"] is False:
        return "failsafe", "stopped: link to the autopilot lost"
    if s["ready"] is False:
        return "starting", "starting up"
    last = r.events[-1] if r.events else None
    if last is not None and last["event"] == "failsafe" and now_s - r.failsafe_s <= FAILSAFE_SHOW_S:
        return "failsafe", f"stopped: {last.get('reason') or 'failsafe'}"
    pm = s["planner_mode"]
    if s["paused"] or pm == "paused":
        return "stopped", "stopped by the operator"
    if pm == "motion_to_goal":
        if now_s - r.left_follow_s <= LEAVING_SHOW_S and r.followed:
            return "leaving", f"leaving the obstacle ({r.followed.replace('_', ' ')} ended)"
        return "to_goal", "driving to the goal"
    if pm in FOLLOW_LABELS:
        return pm, FOLLOW_LABELS[pm]
    if pm not in (None, "idle", "done"):
        return "other", pm
    if s["goal"] is not None:
        return "starting", "goal accepted, engaging"
    if last is not None:
        ev = last["event"]
        if ev == "reached":
            return "stopped", f"stopped: reached {last.get('goal_id') or 'the goal'}"
        if ev == "unreachable":
            return "stopped", f"stopped: unreachable ({last.get('reason') or 'no way found'})"
        if ev == "failsafe":
            return "failsafe", f"stopped: {last.get('reason') or 'failsafe'}"
        if ev == "pilot_override":
            return "pilot", f"pilot took over ({last.get('mode') or '?'})"
    if s["mode"] is not None and s["mode"] not in PARKED:
        return "pilot", f"pilot has it ({s['mode']})"
    return "idle", "idle, waiting for a goal"


@dataclass(frozen=True)
class AckHeard:
    rover: str
    ack: Ack


class FleetModel:
    def __init__(self, trail_s: float = 300.0, max_rovers: int = MAX_ROVERS) -> None:
        self.trail_s = trail_s
        self.max_rovers = max_rovers
        self.rovers: dict[str, Rover] = {}
        self.accepted: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()

    def _drop(self, reason: str) -> list[dict[str, Any]]:
        self.dropped[reason] += 1
        return []

    def feed(self, topic: str, payload: bytes, now_s: float) -> list[dict[str, Any]] | AckHeard:
        """One message at server wall time ``now_s``: updates for the pages (an ack goes to the
        control side instead). Never raises."""
        parts = topic.split("/")
        if len(parts) != 3 or parts[0] != ROOT:
            return self._drop("topic")
        vid, kind = parts[1], parts[2]
        if not VEHICLE_ID.match(vid):
            return self._drop("vehicle id")
        if kind not in MAX_BYTES:
            return self._drop("kind")
        if len(payload) > MAX_BYTES[kind]:
            return self._drop(f"{kind}: over {MAX_BYTES[kind]} bytes")
        if kind == "ack":
            ack = parse_ack(payload)
            if ack is None:
                return self._drop("ack: unreadable")
            self.accepted[kind] += 1
            return AckHeard(vid, ack)
        rover = self.rovers.get(vid)
        if rover is None:
            if len(self.rovers) >= self.max_rovers:
                return self._drop("too many rovers")
            if kind == "online" and not payload:
                return []   # a retained flag being cleared for a rover never seen: nothing to show
            rover = Rover(vid)
        try:
            update = self._apply(rover, kind, payload, now_s)
        except Unreadable as exc:
            return self._drop(f"{kind}: {exc}")
        self.rovers[vid] = rover
        rover.heard_s = now_s
        self.accepted[kind] += 1
        return [update]

    def _apply(self, rover: Rover, kind: str, payload: bytes, now_s: float) -> dict[str, Any]:
        if kind == "online":
            rover.online = clean_online(payload)
            rover.status = rover_status(rover, now_s)
            return {"k": "online", "id": rover.id, "on": rover.online, "st": list(rover.status), "rx": now_s}
        doc = load_object(payload, MAX_BYTES[kind])
        if isinstance(doc, str):
            raise Unreadable(doc.split(":")[0])
        if kind == "state":
            state = clean_state(doc)
            self._note_mode(rover, state, now_s)
            rover.state = state
            rover.status = rover_status(rover, now_s)
            point = self._trail(rover, state, now_s)
            return {"k": "state", "id": rover.id, "s": state, "st": list(rover.status), "tr": point, "rx": now_s}
        if kind == "scan":
            rover.scan = clean_scan(doc)
            return {"k": "scan", "id": rover.id, "sc": rover.scan, "rx": now_s}
        event = clean_event(doc)
        event["rx"] = now_s
        rover.events.append(event)
        if event["event"] == "failsafe" and event.get("goal_kept"):
            rover.failsafe_s = now_s
        rover.status = rover_status(rover, now_s)
        return {"k": "event", "id": rover.id, "ev": event, "st": list(rover.status), "rx": now_s}

    @staticmethod
    def _note_mode(rover: Rover, state: dict[str, Any], now_s: float) -> None:
        before = None if rover.state is None else rover.state["planner_mode"]
        now_mode = state["planner_mode"]
        if before in FOLLOW_LABELS and now_mode == "motion_to_goal":
            rover.followed, rover.left_follow_s = before, now_s
        elif now_mode != "motion_to_goal":
            rover.followed, rover.left_follow_s = None, -math.inf

    def _trail(self, rover: Rover, state: dict[str, Any], now_s: float) -> list[Any] | None:
        trail = rover.trail
        while trail and now_s - trail[0][0] > self.trail_s:
            trail.popleft()
        x, y = state["x_m"], state["y_m"]
        if x is None or y is None:
            return None
        if trail:
            t0, x0, y0 = trail[-1][0], trail[-1][1], trail[-1][2]
            gap = now_s - t0
            if gap < TRAIL_MIN_GAP_S or (gap < TRAIL_STILL_GAP_S and math.hypot(x - x0, y - y0) < TRAIL_MIN_MOVE_M):
                return None
        point = [now_s, x, y, state["lat_deg"], state["lon_deg"]]
        trail.append(point)
        return point

    def refresh(self, now_s: float) -> list[dict[str, Any]]:
        """Status changes that come with time alone (a "leaving" or a failsafe label running out)."""
        out = []
        for rover in self.rovers.values():
            status = rover_status(rover, now_s)
            if status != rover.status:
                rover.status = status
                out.append({"k": "status", "id": rover.id, "st": list(status), "rx": now_s})
        return out

    def snapshot(self) -> list[dict[str, Any]]:
        return [self.rovers[vid].view() for vid in sorted(self.rovers)]

    def drops(self) -> dict[str, int]:
        return dict(sorted(self.dropped.items()))


def to_json(doc: Any) -> str:
    """For the page: compact, and never a NaN (the sanitizers leave none; this makes sure)."""
    return json.dumps(doc, allow_nan=False, separators=(",", ":"))
