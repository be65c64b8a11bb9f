"""MQTT payloads made safe for the page: every field checked, typed and bounded, the rest dropped.

Anyone who can publish on the broker can put anything in a payload, so the map never passes a
payload through: each kind has a whitelist of fields, numbers must be finite and in range
(a NaN or 1e400 becomes ``null``), strings are cut to a length and stripped of control and
bidirectional-override characters (which could make a label lie about what follows it), lists
are capped. What cannot be read at all is a drop with a reason, counted by the model. The page
still treats every string as text (it never parses data as HTML); this is the first of the
two walls.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

MAX_LOCAL_M = 1e6
MAX_POINTS = 512
TEXT_CHARS = 64
REASON_CHARS = 200
# C0 and C1 controls, and the Unicode bidirectional embeddings, overrides and isolates
_UNSAFE_CHARS = re.compile("[\x00-\x1f\x7f-\x9f\u061c\u200e\u200f\u202a-\u202e\u2066-\u2069]")


class Unreadable(ValueError):
    """A payload of the right JSON kind whose content cannot be used at all."""


def text(value: Any, max_chars: int = TEXT_CHARS) -> str | None:
    if not isinstance(value, str):
        return None
    return _UNSAFE_CHARS.sub("", value)[:max_chars]


def number(value: Any, lo: float = -MAX_LOCAL_M, hi: float = MAX_LOCAL_M) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        f = float(value)
    except OverflowError:   # an int too large for a float
        return None
    return f if math.isfinite(f) and lo <= f <= hi else None


def flag(value: Any) -> bool | None:
    return value if isinstance(value, bool) else None


def _goal(value: Any) -> dict[str, Any] | None:
    if not isinstance(value, Mapping):
        return None
    x, y = number(value.get("x_m")), number(value.get("y_m"))
    if x is None or y is None:
        return None
    return {"id": text(value.get("id")), "x_m": x, "y_m": y}


def clean_state(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The fields of docs/mqtt.md ``state`` the map uses, each valid or null."""
    heading = number(doc.get("heading_deg"), -1e6, 1e6)
    return {
        "t_s": number(doc.get("t_s"), -1e12, 1e12),
        "x_m": number(doc.get("x_m")), "y_m": number(doc.get("y_m")),
        "lat_deg": number(doc.get("lat_deg"), -90.0, 90.0), "lon_deg": number(doc.get("lon_deg"), -180.0, 180.0),
        "heading_deg": None if heading is None else heading % 360.0,
        "speed_mps": number(doc.get("speed_mps"), 0.0, 1000.0),
        "mode": text(doc.get("mode"), 32), "armed": flag(doc.get("armed")),
        "planner": text(doc.get("planner"), 32), "planner_mode": text(doc.get("planner_mode"), 32),
        "goal": _goal(doc.get("goal")), "paused": flag(doc.get("paused")),
        "nearest_obstacle_m": number(doc.get("nearest_obstacle_m"), 0.0, 1e4),
        "link_ok": flag(doc.get("link_ok")), "ready": flag(doc.get("ready")),
    }


def clean_scan(doc: Mapping[str, Any]) -> dict[str, Any]:
    """docs/mqtt.md ``scan``: points kept only as finite [north, east] pairs, at most MAX_POINTS."""
    raw = doc.get("points")
    if not isinstance(raw, list):
        raise Unreadable("scan without a points list")
    points: list[list[float]] = []
    for p in raw[:MAX_POINTS]:
        if isinstance(p, list) and len(p) == 2:
            n, e = number(p[0]), number(p[1])
            if n is not None and e is not None:
                points.append([n, e])
    heading = number(doc.get("heading_deg"), -1e6, 1e6)
    beams = number(doc.get("beams"), 0, 1e5)
    return {
        "t_s": number(doc.get("t_s"), -1e12, 1e12),
        "x_m": number(doc.get("x_m")), "y_m": number(doc.get("y_m")),
        "heading_deg": None if heading is None else heading % 360.0,
        "max_range_m": number(doc.get("max_range_m"), 0.0, 1e4),
        "beams": None if beams is None else int(beams),
        "points": points,
    }


def clean_event(doc: Mapping[str, Any]) -> dict[str, Any]:
    """docs/mqtt.md ``event``: the event name and the extra fields any event may carry."""
    name = text(doc.get("event"), 32)
    if not name:
        raise Unreadable("event without an event name")
    out: dict[str, Any] = {"event": name, "goal_id": text(doc.get("goal_id")),
                           "t_s": number(doc.get("t_s"), -1e12, 1e12)}
    for key in ("reason", "mode", "side"):
        if key in doc:
            out[key] = text(doc[key], REASON_CHARS if key == "reason" else 32)
    for key in ("x_m", "y_m", "nearest_m"):
        if key in doc:
            out[key] = number(doc[key])
    for key in ("goal_kept", "armed"):
        if key in doc:
            out[key] = flag(doc[key])
    return out


def clean_online(payload: bytes) -> bool:
    """``true`` or ``false``, nothing else."""
    word = payload.strip()
    if word == b"true":
        return True
    if word == b"false":
        return False
    raise Unreadable("online is neither true nor false")
