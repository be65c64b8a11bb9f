"""What an operator sends a rover, checked on the way out, and the ack that answers it. Sans-IO.

Shared by ``rover-iba-fleet goal`` / ``command`` and the fleet map's web server, so a goal
clicked on the map and a goal typed in a terminal are one path: the same JSON document on the
same topic at QoS 1, first parsed by the very functions the rover applies
(:func:`~rover_iba.mqtt.protocol.parse_goal`, :func:`~rover_iba.mqtt.protocol.parse_command`),
so nothing that the rover would refuse as malformed leaves the operator's side.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass
from typing import Any

from rover_iba.mqtt.protocol import (
    COMMANDS,
    GOAL_ID,
    VEHICLE_ID,
    Refusal,
    Topics,
    load_object,
    parse_command,
    parse_goal,
)

REQUEST_QOS = 1
MAX_ACK_BYTES = 1024
MAX_REASON_CHARS = 200


@dataclass(frozen=True)
class Request:
    """A goal or command ready to publish: its topic, its id (the ack carries it back) and payload."""

    rover: str
    kind: str          # "goal" or "command"
    id: str
    topic: str
    payload: bytes
    doc: dict[str, Any]


@dataclass(frozen=True)
class Ack:
    id: str | None
    accepted: bool
    reason: str = ""


def new_id(prefix: str) -> str:
    """A fresh request id: ``prefix-`` and 8 hex digits (unique enough for one operator's acks)."""
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def _rover_refusal(rover: str, request_id: str | None) -> Refusal | None:
    if not isinstance(rover, str) or not VEHICLE_ID.match(rover):
        return Refusal(request_id, "rover: expected 1-64 letters, digits, '-' or '_'")
    return None


def goal_request(rover: str, goal_id: str, *, north_m: float | None = None, east_m: float | None = None,
                 lat_deg: float | None = None, lon_deg: float | None = None) -> Request | Refusal:
    """A goal in local NED metres (north, east) or latitude/longitude, or why it cannot go out."""
    if not isinstance(goal_id, str) or not GOAL_ID.match(goal_id):
        return Refusal(None, "id: expected a string of 1-64 printable characters")
    refusal = _rover_refusal(rover, goal_id)
    if refusal is not None:
        return refusal
    local = north_m is not None or east_m is not None
    if local == (lat_deg is not None or lon_deg is not None):
        return Refusal(goal_id, "expected x_m and y_m, or lat_deg and lon_deg")
    doc: dict[str, Any] = ({"id": goal_id, "x_m": north_m, "y_m": east_m} if local
                           else {"id": goal_id, "lat_deg": lat_deg, "lon_deg": lon_deg})
    try:
        payload = json.dumps(doc, allow_nan=False).encode()
    except (ValueError, TypeError):
        return Refusal(goal_id, "coordinates: expected finite numbers")
    parsed = parse_goal(payload, 0.0)   # the rover's own parser; its rate limit stays the rover's
    if isinstance(parsed, Refusal):
        return parsed
    return Request(rover, "goal", goal_id, Topics.for_vehicle(rover).goal, payload, doc)


def command_request(rover: str, command_id: str, command: str) -> Request | Refusal:
    """``stop``, ``resume`` or ``hold`` for a rover, or why it cannot go out."""
    if not isinstance(command_id, str) or not GOAL_ID.match(command_id):
        return Refusal(None, "id: expected a string of 1-64 printable characters")
    refusal = _rover_refusal(rover, command_id)
    if refusal is not None:
        return refusal
    if command not in COMMANDS:
        return Refusal(command_id, f"command: expected one of {', '.join(COMMANDS)}")
    doc = {"id": command_id, "command": command}
    payload = json.dumps(doc).encode()
    parsed = parse_command(payload)
    if isinstance(parsed, Refusal):
        return parsed
    return Request(rover, "command", command_id, Topics.for_vehicle(rover).command, payload, doc)


def parse_ack(payload: bytes) -> Ack | None:
    """A rover's ack, or None for anything that is not one (never raises)."""
    data = load_object(payload, MAX_ACK_BYTES)
    if isinstance(data, str):
        return None
    rid, accepted, reason = data.get("id"), data.get("accepted"), data.get("reason", "")
    if not (rid is None or isinstance(rid, str)) or not isinstance(accepted, bool) or not isinstance(reason, str):
        return None
    return Ack(rid, accepted, reason[:MAX_REASON_CHARS])
