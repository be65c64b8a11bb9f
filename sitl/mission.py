"""The vehicle's mission store and the MAVLink mission protocol, per link.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1) -> MISSION_ITEM_INT ... -> MISSION_ACK.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_REQUEST ->
MISSION_ITEM_INT / MISSION_ITEM -> MISSION_ACK from the client. Items are kept exactly as
uploaded (item 0 is home, rewritten when the vehicle sets its home, as ArduPilot's AP_Mission
does). Only MAV_MISSION_TYPE_MISSION is stored; fence and rally lists read as empty and refuse
uploads, so ground stations that ask for them at connect time get an answer.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

from rover_iba.mavlink.dialect import MAVMessage, mavlink

GLOBAL_ITEM_FRAMES = {0, 3, 5, 6, 10, 11}
RETRY_S = 1.0
MAX_RETRIES = 5


@dataclass(frozen=True)
class MissionItem:
    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_int(cls, m: MAVMessage) -> MissionItem:
        return cls(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                   m.param3, m.param4, m.x, m.y, m.z)

    @classmethod
    def from_float(cls, m: MAVMessage) -> MissionItem | None:
        if not (math.isfinite(m.x) and math.isfinite(m.y)):
            return None
        scale = 1e7 if m.frame in GLOBAL_ITEM_FRAMES else 1e4
        x, y = m.x * scale, m.y * scale
        if not (abs(x) < 2**31 and abs(y) < 2**31):
            return None
        return cls(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                   m.param3, m.param4, round(x), round(y), m.z)

    def int_message(self, target_system: int, target_component: int) -> MAVMessage:
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y,
            self.z, mavlink.MAV_MISSION_TYPE_MISSION)

    def float_message(self, target_system: int, target_component: int) -> MAVMessage:
        scale = 1e7 if self.frame in GLOBAL_ITEM_FRAMES else 1e4
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x / scale,
            self.y / scale, self.z, mavlink.MAV_MISSION_TYPE_MISSION)

    def to_json(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> MissionItem:
        """An item from the storage file; raises ValueError when the entry is not a valid item."""
        try:
            fields: dict[str, Any] = {k: (math.nan if d[k] is None else d[k]) for k in cls.__dataclass_fields__}
        except (KeyError, TypeError):
            raise ValueError(f"not a mission item: {d!r}"[:120]) from None
        for k, v in fields.items():
            want = float if k in ("param1", "param2", "param3", "param4", "z") else int
            if isinstance(v, bool) or not isinstance(v, want if want is int else (int, float)):
                raise ValueError(f"mission item field {k}: {v!r}")
        item = cls(**fields)
        if _invalid(item) is not None:
            raise ValueError(f"mission item {item.seq} out of range")
        return item


def _invalid(item: MissionItem) -> int | None:
    """The MAV_MISSION_RESULT that refuses an item, or None when it can be stored."""
    if item.frame in GLOBAL_ITEM_FRAMES:
        if abs(item.x) > 900_000_000:
            return int(mavlink.MAV_MISSION_INVALID_PARAM5_X)
        if abs(item.y) > 1_800_000_000:
            return int(mavlink.MAV_MISSION_INVALID_PARAM6_Y)
    if not math.isfinite(item.z):
        return int(mavlink.MAV_MISSION_INVALID_PARAM7)
    if not 0 <= item.frame <= 21:
        return int(mavlink.MAV_MISSION_UNSUPPORTED_FRAME)
    return None


@dataclass
class _Upload:
    count: int
    items: list[MissionItem]
    last_request_t: float
    peer: tuple[int, int]
    retries: int = 0


class MissionStore:
    """The stored mission plus one transfer state per link; handlers return replies."""

    def __init__(self, items: list[MissionItem] | None = None) -> None:
        self.items: list[MissionItem] = items or []
        self.current_seq = 0
        self._uploads: dict[int, _Upload] = {}
        self.changed = False  # set when the stored mission changes (for persistence)

    def set_home(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        home = MissionItem(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0,
                           0.0, 0.0, round(lat_deg * 1e7), round(lon_deg * 1e7), alt_m)
        if self.items:
            self.items[0] = replace(home, current=self.items[0].current)
        else:
            self.items = [home]
        self.changed = True

    def _ack(self, peer: tuple[int, int], result: int, mission_type: int) -> MAVMessage:
        return mavlink.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type)

    def _request(self, peer: tuple[int, int], seq: int) -> MAVMessage:
        return mavlink.MAVLink_mission_request_int_message(peer[0], peer[1], seq, mavlink.MAV_MISSION_TYPE_MISSION)

    def handle(self, link: int, msg: MAVMessage, peer: tuple[int, int], now_s: float) -> list[MAVMessage]:
        kind = msg.get_type()
        mtype = getattr(msg, "mission_type", 0)
        if kind == "MISSION_COUNT":
            if mtype != mavlink.MAV_MISSION_TYPE_MISSION:
                result = mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
                return [self._ack(peer, result, mtype)]
            if msg.count == 0:
                self.items, self.changed = [], True
                return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)]
            if msg.count > 700:
                return [self._ack(peer, mavlink.MAV_MISSION_NO_SPACE, mtype)]
            self._uploads[link] = _Upload(msg.count, [], now_s, peer)
            return [self._request(peer, 0)]
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self._uploads.get(link)
            if up is None or mtype != mavlink.MAV_MISSION_TYPE_MISSION:
                return []
            item = MissionItem.from_int(msg) if kind == "MISSION_ITEM_INT" else MissionItem.from_float(msg)
            refusal = int(mavlink.MAV_MISSION_INVALID) if item is None else _invalid(item)
            if refusal is not None or item is None:
                del self._uploads[link]
                return [self._ack(peer, refusal or int(mavlink.MAV_MISSION_INVALID), mtype)]
            if item.seq != len(up.items):
                return [self._request(peer, len(up.items))]
            up.items.append(item)
            up.last_request_t, up.retries = now_s, 0
            if len(up.items) < up.count:
                return [self._request(peer, len(up.items))]
            self.items, self.changed = up.items, True
            self.current_seq = min(self.current_seq, len(self.items) - 1)
            del self._uploads[link]
            return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)]
        if kind == "MISSION_REQUEST_LIST":
            n = len(self.items) if mtype == mavlink.MAV_MISSION_TYPE_MISSION else 0
            return [mavlink.MAVLink_mission_count_message(peer[0], peer[1], n, mtype)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if mtype != mavlink.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(self.items):
                return [self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)]
            item = self.items[msg.seq]
            return [item.int_message(*peer) if kind == "MISSION_REQUEST_INT" else item.float_message(*peer)]
        if kind == "MISSION_CLEAR_ALL":
            if mtype in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
                self.items, self.changed = self.items[:1], True
            return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)]
        if kind == "MISSION_SET_CURRENT":
            if 0 <= msg.seq < len(self.items):
                self.current_seq = msg.seq
            return []
        return []

    def tick(self, now_s: float) -> list[tuple[int, MAVMessage]]:
        """Re-request stalled uploads and cancel hopeless ones; returns (link, message) pairs."""
        out: list[tuple[int, MAVMessage]] = []
        for link, up in list(self._uploads.items()):
            if now_s - up.last_request_t < RETRY_S:
                continue
            up.retries += 1
            up.last_request_t = now_s
            if up.retries > MAX_RETRIES:
                del self._uploads[link]
                out.append((link, self._ack(up.peer, mavlink.MAV_MISSION_OPERATION_CANCELLED,
                                            mavlink.MAV_MISSION_TYPE_MISSION)))
            else:
                out.append((link, self._request(up.peer, len(up.items))))
        return out

    def forget_link(self, link: int) -> None:
        self._uploads.pop(link, None)

    def to_json(self) -> list[dict[str, Any]]:
        return [i.to_json() for i in self.items]
