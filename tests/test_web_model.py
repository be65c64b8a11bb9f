"""The fleet map's sans-IO parts: payload sanitizing, the model and its status labels, the
per-page outbox, and the page's requests (rover_iba/web/{sanitize,model,outbox,control}.py)."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_iba.mqtt.operator import Ack, command_request, goal_request, parse_ack
from rover_iba.mqtt.protocol import parse_goal
from rover_iba.web.control import MAX_PENDING_PER_SESSION, SESSION_BURST, Control
from rover_iba.web.model import LEAVING_SHOW_S, AckHeard, FleetModel, to_json
from rover_iba.web.outbox import Outbox
from rover_iba.web.sanitize import clean_state, text

STATE: dict[str, Any] = {"t_s": 10.0, "x_m": 1.0, "y_m": 2.0, "lat_deg": -35.36, "lon_deg": 149.16,
                         "heading_deg": 90.0, "speed_mps": 0.4, "mode": "GUIDED", "armed": True, "planner": "iba",
                         "planner_mode": "motion_to_goal", "goal": {"id": "g1", "x_m": 25.0, "y_m": 0.0},
                         "paused": False, "nearest_obstacle_m": 3.2, "link_ok": True, "ready": True}


def state(**changes: Any) -> bytes:
    return json.dumps({**STATE, **changes}).encode()


def feed(model: FleetModel, kind: str, payload: bytes | str, now: float = 100.0, vid: str = "rover1") -> Any:
    raw = payload.encode() if isinstance(payload, str) else payload
    return model.feed(f"rover-iba/{vid}/{kind}", raw, now)


# --- sanitizing ---------------------------------------------------------------------------------

def test_a_state_keeps_only_known_fields_each_typed_or_null() -> None:
    doc = clean_state({**STATE, "x_m": "1.0", "y_m": 1e400, "heading_deg": 450.0, "armed": "yes",
                       "mode": "<b>GUIDED</b>\x1b[31m\u202e", "goal": {"id": "g", "x_m": None, "y_m": 0},
                       "extra": "<script>alert(1)</script>", "speed_mps": True})
    assert "extra" not in doc
    assert doc["x_m"] is None and doc["y_m"] is None and doc["speed_mps"] is None and doc["armed"] is None
    assert doc["heading_deg"] == 90.0 and doc["goal"] is None
    assert doc["mode"] == "<b>GUIDED</b>[31m", "markup stays as text; controls and bidi overrides go"
    assert set(doc) == set(STATE)


@given(st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(),
                    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=12), c, max_size=6),
                    max_leaves=40))
@settings(max_examples=300, deadline=None)
def test_anything_that_parses_as_json_feeds_without_an_exception_and_leaves_json_for_the_page(doc: Any) -> None:
    model = FleetModel()
    for kind in ("state", "scan", "event", "online", "ack"):
        payload = json.dumps(doc if not isinstance(doc, dict) else {**doc, "points": doc.get("x")}).encode()
        out = feed(model, kind, payload)
        if isinstance(out, list):
            for update in out:
                to_json(update)   # raises on NaN or anything not JSON
    for rover in model.rovers.values():
        to_json(rover.view())


def test_hostile_payloads_are_dropped_and_counted_never_raised() -> None:
    model = FleetModel()
    cases = [("state", b"{not json"), ("state", b"\xff\xfe"), ("state", b'{"x_m": NaN}'), ("state", b"[1,2]"),
             ("state", b"x" * 5000), ("scan", b'{"points": 7}'), ("event", b'{"goal_id": "g"}'),
             ("online", b"maybe"), ("state", b"[" * 3000), ("ack", b'{"accepted": "yes"}')]
    for kind, payload in cases:
        assert feed(model, kind, payload) == []
    assert model.feed("rover-iba/<img src=x onerror=alert(1)>/state", state(), 1.0) == []
    assert model.feed("rover-iba/a/b/state", state(), 1.0) == []
    assert model.feed("elsewhere/rover1/state", state(), 1.0) == []
    assert model.feed("rover-iba/rover1/goal", state(), 1.0) == []
    assert model.rovers == {}, "nothing unreadable creates a rover"
    assert sum(model.dropped.values()) == len(cases) + 4
    assert model.dropped["vehicle id"] == 1 and model.dropped["state: over 4096 bytes"] == 1
    assert model.dropped["state: malformed JSON"] == 3   # bad JSON, NaN literal, runaway nesting


def test_strings_are_cut_and_stripped() -> None:
    assert text("a" * 500, 64) == "a" * 64
    assert text("ok\x00\x07\u2066x\u2069") == "okx"
    assert text(5) is None


# --- the model ------------------------------------------------------------------------------------

def test_a_state_becomes_an_update_with_a_status_and_a_trail_point() -> None:
    model = FleetModel()
    (u,) = feed(model, "state", state())
    assert u["k"] == "state" and u["id"] == "rover1" and u["s"]["x_m"] == 1.0
    assert u["st"] == ["to_goal", "driving to the goal"]
    assert u["tr"] == [100.0, 1.0, 2.0, -35.36, 149.16]
    (u2,) = feed(model, "state", state(x_m=1.01), now=100.1)
    assert u2["tr"] is None, "half a second between trail points at most"
    (u3,) = feed(model, "state", state(x_m=1.5), now=100.7)
    assert u3["tr"] is not None
    (u4,) = feed(model, "state", state(x_m=1.5), now=101.5)
    assert u4["tr"] is None, "a rover standing still gets a point only every few seconds"


def test_the_trail_keeps_only_its_window() -> None:
    model = FleetModel(trail_s=10.0)
    for i in range(60):
        feed(model, "state", state(x_m=float(i)), now=float(i))
    trail = model.rovers["rover1"].trail
    assert trail[0][0] >= 59 - 10 and trail[-1][1] == 59.0


def labels(model: FleetModel, steps: list[tuple[str, bytes, float]]) -> list[str]:
    out = []
    for kind, payload, now in steps:
        for u in feed(model, kind, payload, now):
            out.append(u["st"][1])
    return out


def test_the_status_says_what_the_planner_does_and_why_it_stopped() -> None:
    model = FleetModel()
    seen = labels(model, [
        ("online", b"true", 0.0),
        ("state", state(ready=False, planner_mode="idle", goal=None, mode="HOLD"), 1.0),
        ("state", state(planner_mode="idle", goal=None, mode="HOLD"), 2.0),
        ("state", state(planner_mode="idle", mode="HOLD"), 3.0),
        ("state", state(), 4.0),
        ("event", b'{"event": "obstacle", "goal_id": "g1", "t_s": 5, "side": "left"}', 5.0),
        ("state", state(planner_mode="follow_left"), 5.1),
        ("state", state(), 6.0),
        ("state", state(), 6.0 + LEAVING_SHOW_S + 0.5),
        ("state", state(planner_mode="follow_right"), 20.0),
        ("state", state(paused=True), 21.0),
        ("event", b'{"event": "reached", "goal_id": "g1", "t_s": 30}', 30.0),
        ("state", state(planner_mode="idle", goal=None, mode="HOLD"), 30.1),
        ("state", state(planner_mode="idle", goal=None, link_ok=False), 31.0),
        ("online", b"false", 40.0),
    ])
    assert seen == ["no state yet", "starting up", "idle, waiting for a goal", "goal accepted, engaging",
                    "driving to the goal", "driving to the goal", "following left (obstacle on its right)",
                    "leaving the obstacle (follow left ended)", "driving to the goal",
                    "following right (obstacle on its left)", "stopped by the operator", "stopped by the operator",
                    "stopped: reached g1", "stopped: link to the autopilot lost", "offline"]


def test_failsafes_unreachable_and_pilots_have_their_reasons() -> None:
    model = FleetModel()
    idle = state(planner_mode="idle", goal=None, mode="HOLD")
    assert labels(model, [("state", state(), 1.0),
                          ("event", b'{"event": "failsafe", "reason": "stale ranges", "goal_kept": true}', 2.0),
                          ("state", state(), 2.5)]) == ["driving to the goal", "stopped: stale ranges",
                                                        "stopped: stale ranges"]
    assert model.refresh(2.5) == []
    (later,) = model.refresh(10.0)
    assert later["st"] == ["to_goal", "driving to the goal"], "a kept-goal failsafe shows for a few seconds"
    assert labels(model, [("event", b'{"event": "unreachable", "reason": "no way found"}', 11.0),
                          ("state", idle, 11.1)])[-1] == "stopped: unreachable (no way found)"
    assert labels(model, [("event", b'{"event": "pilot_override", "mode": "MANUAL", "armed": true}', 12.0),
                          ("state", state(planner_mode="idle", goal=None, mode="MANUAL"), 12.1)])[-1] == \
        "pilot took over (MANUAL)"
    assert labels(model, [("event", b'{"event": "failsafe", "reason": "GUIDED refused", "goal_kept": false}', 20.0),
                          ("state", idle, 30.0)])[-1] == "stopped: GUIDED refused"
    assert labels(model, [("state", state(planner_mode="some_new_mode"), 31.0)]) == ["some_new_mode"]


def test_acks_go_to_the_control_side_and_rovers_are_capped() -> None:
    model = FleetModel(max_rovers=3)
    heard = feed(model, "ack", b'{"id": "web-1", "accepted": false, "reason": "outside the geofence"}')
    assert heard == AckHeard("rover1", Ack("web-1", False, "outside the geofence"))
    for i in range(5):
        feed(model, "state", state(), vid=f"r{i}")
    assert sorted(model.rovers) == ["r0", "r1", "r2"] and model.dropped["too many rovers"] == 2
    snap = model.snapshot()
    assert [v["id"] for v in snap] == ["r0", "r1", "r2"] and snap[0]["s"]["x_m"] == 1.0


# --- the outbox -----------------------------------------------------------------------------------

def test_the_outbox_keeps_the_latest_state_per_rover_and_every_event_in_order() -> None:
    box = Outbox(max_queued=10)
    for i in range(100):
        box.put("state", "rover1", f"s1-{i}")
        box.put("state", "rover2", f"s2-{i}")
        box.put("scan", "rover1", f"c1-{i}")
    box.put("event", "rover1", "e1")
    box.put("event", "rover1", "e2")
    box.put("state", "rover1", "s1-last")
    items, resync = box.take()
    assert not resync
    assert items == ["s2-99", "c1-99", "e1", "e2", "s1-last"]
    assert box.take() == ([], False)


def test_an_overflowing_outbox_asks_for_a_snapshot() -> None:
    box = Outbox(max_queued=5)
    for i in range(7):
        box.put("event", "r", f"e{i}")
    items, resync = box.take()
    assert resync and items == [] and box.dropped == 6 + 1
    box.put("event", "r", "fresh")
    assert box.take() == (["fresh"], False)


# --- requests from a page ------------------------------------------------------------------------

def test_a_page_goal_is_the_same_document_rover_iba_fleet_sends() -> None:
    control = Control()
    req, answer = control.request("p1", json.dumps({"type": "goal", "req": 3, "rover": "rover1", "x_m": 12.5,
                                                    "y_m": -4.0}), 0.0)
    assert req is not None and answer["state"] == "sent" and answer["req"] == 3 and answer["id"] == req.id
    assert req.topic == "rover-iba/rover1/goal" and req.id.startswith("web-")
    assert parse_goal(req.payload, 0.0) == parse_goal(
        json.dumps({"id": req.id, "x_m": 12.5, "y_m": -4.0}).encode(), 0.0)
    same = goal_request("rover1", req.id, north_m=12.5, east_m=-4.0)
    assert not isinstance(same, type(None)) and getattr(same, "payload", None) == req.payload
    # the ack comes back for this page, once
    assert control.acked("rover2", Ack(req.id, True)) is None, "another rover's ack with the same id"
    page, done = control.acked("rover1", Ack(req.id, False, "outside the geofence: 600 m"))  # type: ignore[misc]
    assert page == "p1" and done["state"] == "refused" and done["reason"] == "outside the geofence: 600 m"
    assert control.acked("rover1", Ack(req.id, True)) is None


@pytest.mark.parametrize(("message", "reason"), [
    ("{not json", "malformed JSON"),
    ('{"type": "goal", "rover": "rover1", "x_m": 1, "y_m": 2}', "req:"),
    ('{"type": "goal", "req": true, "rover": "rover1", "x_m": 1, "y_m": 2}', "req:"),
    ('{"type": "goal", "req": 1, "rover": "rover1", "x_m": NaN, "y_m": 2}', "malformed JSON"),
    ('{"type": "goal", "req": 1, "rover": "rover1", "x_m": 1e400, "y_m": 2}', "coordinates: expected finite"),
    ('{"type": "goal", "req": 1, "rover": "rover1", "x_m": "1", "y_m": 2}', "x_m: expected a number"),
    ('{"type": "goal", "req": 1, "rover": "rover1", "x_m": 1}', "a goal has"),
    ('{"type": "goal", "req": 1, "rover": "rover1", "x_m": 1, "y_m": 2, "speed": 3}', "a goal has"),
    ('{"type": "goal", "req": 1, "rover": "<script>", "x_m": 1, "y_m": 2}', "rover: expected"),
    ('{"type": "goal", "req": 1, "rover": "rover1", "lat_deg": 91, "lon_deg": 2}', "lat_deg: out of range"),
    ('{"type": "command", "req": 1, "rover": "rover1", "command": "dance"}', "command: expected one of"),
    ('{"type": "launch", "req": 1}', "type: expected"),
    ("[1]", "expected a JSON object"),
    ("x" * 2000, "payload of 2000 bytes"),
])
def test_bad_page_messages_are_refused_with_a_reason_and_nothing_is_sent(message: str, reason: str) -> None:
    control = Control()
    req, answer = control.request("p1", message, 0.0)
    assert req is None and answer["state"] == "error" and answer["reason"].startswith(reason), answer
    assert control.pending == {}


def test_requests_are_rate_limited_bounded_and_time_out() -> None:
    control = Control(ack_timeout_s=10.0)
    cmd = '{{"type": "command", "req": {n}, "rover": "rover1", "command": "stop"}}'
    answers = [control.request("p1", cmd.format(n=n), 0.0)[1]["state"] for n in range(SESSION_BURST + 3)]
    assert answers == ["sent"] * SESSION_BURST + ["error"] * 3
    assert control.request("p2", cmd.format(n=1), 0.0)[1]["state"] == "sent", "each page has its own bucket"
    t = 0.0
    while len([p for p in control.pending.values() if p.session == "p1"]) < MAX_PENDING_PER_SESSION:
        t += 1.0
        control.request("p1", cmd.format(n=int(t)), t)
    assert control.request("p1", cmd.format(n=999), t + 5)[1]["reason"].endswith("still waiting for acks")
    expired = control.expire(t + 10.0)
    assert expired and all(doc["state"] == "timeout" for _, doc in expired)
    assert all(p.deadline_s > t + 10.0 for p in control.pending.values())
    control.forget("p2")
    assert not any(p.session == "p2" for p in control.pending.values())


def test_outgoing_requests_are_checked_before_they_leave() -> None:
    assert goal_request("rover1", "g", north_m=math.nan, east_m=0.0).reason.startswith("coordinates")  # type: ignore[union-attr]
    assert goal_request("rover1", "g", north_m=1.0, east_m=1.0, lat_deg=1.0, lon_deg=1.0).reason.startswith("expected")  # type: ignore[union-attr]
    assert goal_request("a/b", "g", north_m=1.0, east_m=1.0).reason.startswith("rover:")  # type: ignore[union-attr]
    assert goal_request("rover1", "has space", north_m=1.0, east_m=1.0).reason.startswith("id:")  # type: ignore[union-attr]
    cmd = command_request("rover1", "c1", "hold")
    assert getattr(cmd, "payload", None) == b'{"id": "c1", "command": "hold"}'
    assert parse_ack(b'{"id": "c1", "accepted": true}') == Ack("c1", True)
    assert parse_ack(b'{"id": 3, "accepted": true}') is None and parse_ack(b"nope") is None
