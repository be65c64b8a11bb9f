"""Topics and JSON payloads of the MQTT bridge, validated without I/O.

Topics, for a vehicle id ``<id>`` (letters, digits, ``-`` and ``_``; no MQTT wildcards)::

    rover-iba/<id>/state    retained, 2-5 Hz: one flat JSON object (state_payload)
    rover-iba/<id>/event    {"event": ..., "goal_id": ..., "t_s": ..., ...}
    rover-iba/<id>/goal     in:  {"id": "...", "x_m": .., "y_m": ..} or {"id": "...", "lat_deg": .., "lon_deg": ..}
    rover-iba/<id>/command  in:  {"command": "stop" | "resume" | "hold"} (optional "id")
    rover-iba/<id>/ack      {"id": <id or null>, "accepted": true | false, "reason": "..."}
    rover-iba/<id>/online   retained true; false as the last will
    rover-iba/<id>/scan     <= 2 Hz: the obstacle points sensed now (rover_iba.mqtt.scan)

Every incoming payload becomes either a request or a :class:`Refusal` with the reason that
goes back on ``ack``: oversized, not UTF-8 JSON, not an object, duplicate / missing / extra
fields, wrong types, NaN or infinity, out of range, outside the geofence, or more goals than
the rate limit allows. Parsing never raises.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

ROOT = "rover-iba"
VEHICLE_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
GOAL_ID = re.compile(r"^[\x21-\x7e]{1,64}$")  # printable ASCII, no spaces
COMMANDS = ("stop", "resume", "hold")
EVENTS = ("goal_accepted", "reached", "unreachable", "obstacle", "failsafe", "pilot_override")
MAX_PAYLOAD_BYTES = 1024
MAX_LOCAL_M = 1e6


@dataclass(frozen=True)
class Topics:
    state: str
    event: str
    goal: str
    command: str
    ack: str
    online: str
    scan: str

    @classmethod
    def for_vehicle(cls, vehicle_id: str) -> Topics:
        if not VEHICLE_ID.match(vehicle_id):
            raise ValueError(f"vehicle id must be 1-64 letters, digits, '-' or '_', got {vehicle_id!r}")
        base = f"{ROOT}/{vehicle_id}"
        return cls(f"{base}/state", f"{base}/event", f"{base}/goal", f"{base}/command", f"{base}/ack",
                   f"{base}/online", f"{base}/scan")


@dataclass(frozen=True)
class Refusal:
    id: str | None
    reason: str


@dataclass(frozen=True)
class GoalRequest:
    """A goal as sent; exactly one of (north_m, east_m) or (lat_deg, lon_deg) is set."""

    id: str
    north_m: float | None = None
    east_m: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None


@dataclass(frozen=True)
class CommandRequest:
    id: str | None
    command: str


class RateLimiter:
    """A token bucket: ``burst`` requests at once, refilled at ``per_s`` a second."""

    def __init__(self, per_s: float = 2.0, burst: int = 3) -> None:
        self.per_s = per_s
        self.burst = burst
        self._tokens = float(burst)
        self._t: float | None = None

    def allow(self, now_s: float) -> bool:
        if self._t is not None:
            self._tokens = min(self.burst, self._tokens + max(0.0, now_s - self._t) * self.per_s)
        self._t = now_s
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


def _no_duplicates(pairs: Sequence[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise ValueError("duplicate field")
    return dict(pairs)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def load_object(payload: bytes, max_bytes: int) -> Mapping[str, Any] | str:
    """The payload as a JSON object, or the reason it is not one: over ``max_bytes``, not UTF-8,
    not JSON (NaN and infinity literals, duplicate keys and runaway nesting included), or not an
    object. Never raises."""
    if len(payload) > max_bytes:
        return f"payload of {len(payload)} bytes is over the {max_bytes}-byte limit"
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError:
        return "not UTF-8"
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_reject_constant)
    except (ValueError, RecursionError) as exc:
        return f"malformed JSON: {str(exc)[:80]}"
    if not isinstance(data, dict):
        return "expected a JSON object"
    return data


def _names(keys: Sequence[str]) -> str:
    """Field names from a payload, quoted and escaped (never raw newlines or terminal codes in a
    log line or an ack), at most 80 characters."""
    return ", ".join(repr(k)[:40] for k in keys)[:80]


def _id_of(data: Mapping[str, Any]) -> str | None:
    v = data.get("id")
    return v if isinstance(v, str) and GOAL_ID.match(v) else None


def _number(data: Mapping[str, Any], key: str, lo: float, hi: float) -> float | str:
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        return f"{key}: expected a number, got {type(v).__name__}"
    try:
        f = float(v)
    except OverflowError:
        return f"{key}: out of range {lo:g}..{hi:g}"
    if not math.isfinite(f):
        return f"{key}: not finite"
    if not lo <= f <= hi:
        return f"{key}: out of range {lo:g}..{hi:g}"
    return f


def parse_goal(payload: bytes, now_s: float, limiter: RateLimiter | None = None,
               max_bytes: int = MAX_PAYLOAD_BYTES) -> GoalRequest | Refusal:
    """A goal request, or why it is refused. Geofence checks need the local position and are the
    caller's (see :meth:`Geofence.refuses`); the rate limit counts every goal that parses."""
    data = load_object(payload, max_bytes)
    if isinstance(data, str):
        return Refusal(None, data)
    gid = _id_of(data)
    if "id" not in data or gid is None:
        return Refusal(None, "id: expected a string of 1-64 printable characters")
    keys = set(data) - {"id"}
    if keys == {"x_m", "y_m"}:
        fields = (("x_m", -MAX_LOCAL_M, MAX_LOCAL_M), ("y_m", -MAX_LOCAL_M, MAX_LOCAL_M))
    elif keys == {"lat_deg", "lon_deg"}:
        fields = (("lat_deg", -90.0, 90.0), ("lon_deg", -180.0, 180.0))
    else:
        extra = sorted(keys - {"x_m", "y_m", "lat_deg", "lon_deg"})
        if extra:
            return Refusal(gid, f"unexpected field(s): {_names(extra)}")
        return Refusal(gid, "expected x_m and y_m, or lat_deg and lon_deg")
    values = []
    for key, lo, hi in fields:
        v = _number(data, key, lo, hi)
        if isinstance(v, str):
            return Refusal(gid, v)
        values.append(v)
    if limiter is not None and not limiter.allow(now_s):
        return Refusal(gid, "too many goals: rate limit")
    if fields[0][0] == "x_m":
        return GoalRequest(gid, north_m=values[0], east_m=values[1])
    return GoalRequest(gid, lat_deg=values[0], lon_deg=values[1])


def parse_command(payload: bytes, max_bytes: int = MAX_PAYLOAD_BYTES) -> CommandRequest | Refusal:
    data = load_object(payload, max_bytes)
    if isinstance(data, str):
        return Refusal(None, data)
    cid = _id_of(data)
    if "id" in data and cid is None:
        return Refusal(None, "id: expected a string of 1-64 printable characters")
    extra = sorted(set(data) - {"id", "command"})
    if extra:
        return Refusal(cid, f"unexpected field(s): {_names(extra)}")
    command = data.get("command")
    if command not in COMMANDS:
        return Refusal(cid, f"command: expected one of {', '.join(COMMANDS)}")
    return CommandRequest(cid, str(command))


def ends_goal(event: Mapping[str, Any]) -> bool:
    """Whether an event document ends its goal: reached, unreachable, pilot_override, or a
    failsafe that dropped it (a stale-data failsafe keeps the goal: ``goal_kept`` true)."""
    kind = event.get("event")
    return kind in ("reached", "unreachable", "pilot_override") or (kind == "failsafe" and not event.get("goal_kept"))


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def ack_payload(request_id: str | None, accepted: bool, reason: str = "") -> bytes:
    doc: dict[str, Any] = {"id": request_id, "accepted": accepted}
    if not accepted:
        doc["reason"] = reason
    return json.dumps(doc, allow_nan=False).encode()


def event_payload(event: str, goal_id: str | None, t_s: float, **extra: Any) -> bytes:
    if event not in EVENTS:
        raise ValueError(f"unknown event {event!r}")
    doc = {"event": event, "goal_id": goal_id, "t_s": _clean(round(t_s, 3)),
           **{k: _clean(v) for k, v in extra.items()}}
    return json.dumps(doc, allow_nan=False, sort_keys=True).encode()


STATE_FIELDS = ("t_s", "x_m", "y_m", "lat_deg", "lon_deg", "heading_deg", "speed_mps", "mode", "armed",
                "planner", "planner_mode", "goal", "nearest_obstacle_m", "link_ok")


def state_payload(state: Mapping[str, Any]) -> bytes:
    """One flat JSON object with at least STATE_FIELDS; non-finite numbers become null."""
    missing = [k for k in STATE_FIELDS if k not in state]
    if missing:
        raise ValueError(f"state lacks {', '.join(missing)}")
    return json.dumps({k: _clean(v) for k, v in state.items()}, allow_nan=False, sort_keys=True).encode()
