"""The MQTT bridge's topics and payloads (issue 5, sans-IO part): every refusal, never a crash."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_iba.mqtt.protocol import (
    STATE_FIELDS,
    CommandRequest,
    GoalRequest,
    RateLimiter,
    Refusal,
    Topics,
    ack_payload,
    ends_goal,
    event_payload,
    parse_command,
    parse_goal,
    state_payload,
)
from rover_iba.orders import Geofence


def test_topics_and_vehicle_ids() -> None:
    t = Topics.for_vehicle("rover1")
    assert (t.state, t.goal, t.ack, t.online) == ("rover-iba/rover1/state", "rover-iba/rover1/goal",
                                                 "rover-iba/rover1/ack", "rover-iba/rover1/online")
    for bad in ("", "a/b", "+", "#", "r" * 65, "rover 1"):
        with pytest.raises(ValueError):
            Topics.for_vehicle(bad)


def test_valid_goals() -> None:
    assert parse_goal(b'{"id": "g1", "x_m": 12.0, "y_m": -4.5}', 0.0) == GoalRequest("g1", 12.0, -4.5)
    assert parse_goal(b'{"id": "g2", "lat_deg": -35.36, "lon_deg": 149.16}', 0.0) == \
        GoalRequest("g2", lat_deg=-35.36, lon_deg=149.16)
    assert parse_goal(b'{"y_m": 3, "x_m": 4, "id": "int-ok"}', 0.0) == GoalRequest("int-ok", 4.0, 3.0)


@pytest.mark.parametrize(("payload", "gid", "reason"), [
    (b"{not json", None, "malformed JSON"),
    (b"\xff\xfe", None, "not UTF-8"),
    (b"[1, 2]", None, "expected a JSON object"),
    (b'{"x_m": 1, "y_m": 2}', None, "id:"),
    (b'{"id": 7, "x_m": 1, "y_m": 2}', None, "id:"),
    (b'{"id": "has space", "x_m": 1, "y_m": 2}', None, "id:"),
    (b'{"id": "g", "x_m": 1}', "g", "expected x_m and y_m"),
    (b'{"id": "g", "x_m": 1, "y_m": 2, "speed": 9}', "g", "unexpected field(s): 'speed'"),
    (b'{"id": "g", "x_m": 1, "lon_deg": 2}', "g", "expected x_m and y_m"),
    (b'{"id": "g", "x_m": "1", "y_m": 2}', "g", "x_m: expected a number"),
    (b'{"id": "g", "x_m": true, "y_m": 2}', "g", "x_m: expected a number"),
    (b'{"id": "g", "x_m": NaN, "y_m": 2}', None, "malformed JSON"),
    (b'{"id": "g", "x_m": Infinity, "y_m": 2}', None, "malformed JSON"),
    (b'{"id": "g", "x_m": 1e400, "y_m": 2}', "g", "x_m: not finite"),
    (b'{"id": "g", "x_m": 2e6, "y_m": 2}', "g", "x_m: out of range"),
    (b'{"id": "g", "lat_deg": 91, "lon_deg": 2}', "g", "lat_deg: out of range"),
    (b'{"id": "g", "id": "h", "x_m": 1, "y_m": 2}', None, "malformed JSON: duplicate field"),
    (b'{"id": "g", "x_m": ' + b"1" * 2000 + b', "y_m": 2}', None, "over the 1024-byte limit"),
    (b"[" * 500 + b"]" * 500, None, "expected a JSON object"),  # deep nesting fits the limit only this shallow
])
def test_refused_goals_say_why(payload: bytes, gid: str | None, reason: str) -> None:
    out = parse_goal(payload, 0.0)
    assert isinstance(out, Refusal) and out.id == gid and reason in out.reason, out


def test_rate_limit_refuses_bursts_and_recovers() -> None:
    limiter = RateLimiter(per_s=2.0, burst=3)
    goal = b'{"id": "g", "x_m": 1, "y_m": 2}'
    results = [parse_goal(goal, 0.0, limiter) for _ in range(5)]
    assert [isinstance(r, GoalRequest) for r in results] == [True, True, True, False, False]
    assert isinstance(results[3], Refusal) and "rate limit" in results[3].reason
    assert isinstance(parse_goal(goal, 0.6, limiter), GoalRequest)  # 1.2 tokens back
    assert isinstance(parse_goal(goal, 0.6, limiter), Refusal)
    assert isinstance(parse_goal(b"{bad", 0.6, limiter), Refusal)  # malformed input costs no token


def test_geofence_radius_and_polygon() -> None:
    fence = Geofence()
    assert fence.refuses(300.0, 300.0) is None
    assert "outside the geofence" in (fence.refuses(400.0, 400.0) or "")
    square = Geofence(radius_m=1000.0, polygon=((-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)))
    assert square.refuses(5.0, 5.0) is None and square.refuses(15.0, 0.0) == "outside the geofence polygon"


def test_commands() -> None:
    assert parse_command(b'{"command": "stop"}') == CommandRequest(None, "stop")
    assert parse_command(b'{"id": "c1", "command": "hold"}') == CommandRequest("c1", "hold")
    for payload, reason in ((b'{"command": "launch"}', "command: expected one of"),
                            (b'{"command": "stop", "force": 1}', "unexpected field(s): 'force'"),
                            (b'{"id": 3, "command": "stop"}', "id:"), (b"null", "expected a JSON object")):
        out = parse_command(payload)
        assert isinstance(out, Refusal) and reason in out.reason


def test_outgoing_payloads_are_strict_json() -> None:
    assert json.loads(ack_payload("g1", True)) == {"id": "g1", "accepted": True}
    assert json.loads(ack_payload(None, False, "bad")) == {"id": None, "accepted": False, "reason": "bad"}
    ev = json.loads(event_payload("reached", "g1", 12.34567, path_m=math.nan))
    assert ev == {"event": "reached", "goal_id": "g1", "t_s": 12.346, "path_m": None}
    with pytest.raises(ValueError):
        event_payload("exploded", None, 0.0)
    state = dict.fromkeys(STATE_FIELDS, 0.0) | {"nearest_obstacle_m": math.inf, "goal": None, "armed": False}
    doc = json.loads(state_payload(state))
    assert doc["nearest_obstacle_m"] is None and set(STATE_FIELDS) <= set(doc)
    with pytest.raises(ValueError, match="lacks"):
        state_payload({"t_s": 1.0})


@settings(max_examples=400, deadline=None)
@given(st.one_of(st.binary(max_size=1500),
                 st.recursive(st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=20)),
                              lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                              max_leaves=12).map(lambda v: json.dumps(v).encode())))
def test_any_payload_is_a_request_or_a_refusal(payload: bytes) -> None:
    goal = parse_goal(payload, 0.0)
    assert isinstance(goal, GoalRequest | Refusal)
    if isinstance(goal, GoalRequest):
        values = [v for v in (goal.north_m, goal.east_m, goal.lat_deg, goal.lon_deg) if v is not None]
        assert len(values) == 2 and all(math.isfinite(v) for v in values)
    assert isinstance(parse_command(payload), CommandRequest | Refusal)


def test_hostile_field_names_are_escaped_in_the_reason() -> None:
    forged = "\n12:00:00 INFO goal accepted\x1b[2J"
    ref = parse_goal(json.dumps({"id": "g", "x_m": 1, "y_m": 2, forged: 1}).encode(), 0.0)
    assert isinstance(ref, Refusal) and "\n" not in ref.reason and "\x1b" not in ref.reason
    assert ref.reason.startswith("unexpected field(s): '\\n12:00:00")


def test_which_events_end_a_goal() -> None:
    assert ends_goal({"event": "reached"}) and ends_goal({"event": "pilot_override"})
    assert ends_goal({"event": "failsafe", "goal_kept": False}) and ends_goal({"event": "failsafe"})
    assert not ends_goal({"event": "failsafe", "goal_kept": True})   # stale data: it drives on
    assert not ends_goal({"event": "obstacle"}) and not ends_goal({"event": "goal_accepted"})
