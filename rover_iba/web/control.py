"""Goals and commands from the pages: checked, sent as the operator, answered with the rover's ack.
Sans-IO.

A page sends one JSON object per request::

    {"type": "goal", "req": 7, "rover": "rover1", "x_m": 12.0, "y_m": -4.5}
    {"type": "goal", "req": 8, "rover": "rover1", "lat_deg": -35.36, "lon_deg": 149.16}
    {"type": "command", "req": 9, "rover": "rover1", "command": "stop"}

and gets replies carrying its ``req``: ``sent`` (published, with the request's id), then
``accepted`` or ``refused`` with the rover's reason, or ``timeout`` after ACK_TIMEOUT_S. A
message that cannot be used gets ``error`` with the reason at once and nothing is published.
The document that goes to the broker is built by :mod:`rover_iba.mqtt.operator`, as for
``rover-iba-fleet goal``. Each session may send SESSION_BURST requests at once, then
SESSION_PER_S a second, with at most MAX_PENDING_PER_SESSION waiting for acks.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

from rover_iba.mqtt.operator import Ack, Request, command_request, goal_request, new_id
from rover_iba.mqtt.protocol import RateLimiter, Refusal, load_object

ACK_TIMEOUT_S = 10.0
MAX_MESSAGE_BYTES = 1024
MAX_PENDING_PER_SESSION = 20
SESSION_BURST = 5
SESSION_PER_S = 2.0
GOAL_FIELDS = ({"type", "req", "rover", "x_m", "y_m"}, {"type", "req", "rover", "lat_deg", "lon_deg"})
COMMAND_FIELDS = {"type", "req", "rover", "command"}


@dataclass(frozen=True)
class Pending:
    session: str
    req: int
    rover: str
    kind: str
    id: str
    deadline_s: float


def reply(req: int | None, state: str, reason: str = "", rover: str | None = None, kind: str | None = None,
          request_id: str | None = None) -> dict[str, Any]:
    return {"type": "reply", "req": req, "state": state, "reason": reason, "rover": rover, "kind": kind,
            "id": request_id}


class Control:
    def __init__(self, ack_timeout_s: float = ACK_TIMEOUT_S, id_prefix: str = "web") -> None:
        self.ack_timeout_s = ack_timeout_s
        self.id_prefix = id_prefix
        self.pending: dict[tuple[str, str], Pending] = {}
        self._limiters: dict[str, RateLimiter] = {}
        self.counts: Counter[str] = Counter()

    def request(self, session: str, raw: str | bytes, now_s: float) -> tuple[Request | None, dict[str, Any]]:
        """A page's message: the request to publish (or None) and the reply to send the page now."""
        payload = raw.encode() if isinstance(raw, str) else raw
        data = load_object(payload, MAX_MESSAGE_BYTES)
        if isinstance(data, str):
            return self._error(None, data)
        req = data.get("req")
        if isinstance(req, bool) or not isinstance(req, int) or not 0 <= req < 2**31:
            return self._error(None, "req: expected an integer 0..2^31-1")
        kind = data.get("type")
        keys = set(data)
        if kind == "goal" and keys not in GOAL_FIELDS:
            return self._error(req, "a goal has type, req, rover and x_m, y_m or lat_deg, lon_deg")
        if kind == "command" and keys != COMMAND_FIELDS:
            return self._error(req, "a command has type, req, rover and command")
        if kind not in ("goal", "command"):
            return self._error(req, "type: expected goal or command")
        mine = [p for p in self.pending.values() if p.session == session]
        if len(mine) >= MAX_PENDING_PER_SESSION:
            return self._error(req, f"{MAX_PENDING_PER_SESSION} requests are still waiting for acks")
        limiter = self._limiters.setdefault(session, RateLimiter(SESSION_PER_S, SESSION_BURST))
        if not limiter.allow(now_s):
            return self._error(req, "too many requests: rate limit")
        rover = data["rover"]
        request_id = new_id(self.id_prefix)
        made: Request | Refusal
        if kind == "goal":
            made = goal_request(rover, request_id, north_m=data.get("x_m"), east_m=data.get("y_m"),
                                lat_deg=data.get("lat_deg"), lon_deg=data.get("lon_deg"))
        else:
            made = command_request(rover, request_id, data["command"])
        if isinstance(made, Refusal):
            return self._error(req, made.reason)
        self.pending[(made.rover, made.id)] = Pending(session, req, made.rover, made.kind, made.id,
                                                      now_s + self.ack_timeout_s)
        self.counts["sent"] += 1
        return made, reply(req, "sent", rover=made.rover, kind=made.kind, request_id=made.id)

    def _error(self, req: int | None, reason: str) -> tuple[None, dict[str, Any]]:
        self.counts["error"] += 1
        return None, reply(req, "error", reason[:200])

    def acked(self, rover: str, ack: Ack) -> tuple[str, dict[str, Any]] | None:
        """The rover's ack of one of our requests: the session to tell, and what. None for others' acks."""
        if ack.id is None:
            return None
        p = self.pending.pop((rover, ack.id), None)
        if p is None:
            return None
        state = "accepted" if ack.accepted else "refused"
        self.counts[state] += 1
        return p.session, reply(p.req, state, ack.reason, p.rover, p.kind, p.id)

    def failed(self, request: Request, reason: str) -> tuple[str, dict[str, Any]] | None:
        """The broker did not take a request: its session is told, and it waits no more."""
        p = self.pending.pop((request.rover, request.id), None)
        if p is None:
            return None
        self.counts["error"] += 1
        return p.session, reply(p.req, "error", reason[:200], p.rover, p.kind, p.id)

    def expire(self, now_s: float) -> list[tuple[str, dict[str, Any]]]:
        """Requests with no ack by their deadline: a ``timeout`` reply each."""
        out = []
        for key, p in list(self.pending.items()):
            if now_s >= p.deadline_s:
                del self.pending[key]
                self.counts["timeout"] += 1
                out.append((p.session, reply(p.req, "timeout", f"no ack within {self.ack_timeout_s:g} s "
                                             f"(is {p.rover} online?)", p.rover, p.kind, p.id)))
        return out

    def forget(self, session: str) -> None:
        """A page went away: its requests are no longer anyone's to answer."""
        for key in [k for k, p in self.pending.items() if p.session == session]:
            del self.pending[key]
        self._limiters.pop(session, None)
