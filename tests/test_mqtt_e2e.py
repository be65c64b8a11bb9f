"""The MQTT bridge for real: a broker (mosquitto, or amqtt where it is absent), the SITL and
``rover-iba --serve --mqtt`` as processes on loopback, and an operator client."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import itertools
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

from rover_iba.mqtt.protocol import STATE_FIELDS
from rover_iba.mqtt.scan import SCAN_MAX_BYTES
from rover_iba.world import load_world
from tests.broker_process import ROOT, Broker, Operator, need_mosquitto, run_broker
from tests.sitl_process import ServiceProcess, frames_from, free_udp_port, run_sitl, start_service
from tests.timing import measured_once, wall_limit_s

pytestmark = pytest.mark.slow
NOMINAL = 10.0   # x10.0 on an idle machine, for 3 rover(s) at once (tests/timing.py)


speedup = measured_once(NOMINAL, runs=3)
# a fleet rover boots in HOLD (ArduPilot's INITIAL_MODE = 4): MQTT goals never take a rover
# out of MANUAL, where a pilot may be driving it (docs/mqtt.md)
PARKED_AT_BOOT = ("--param", "INITIAL_MODE=4")


def serve(tmp_path: Path, broker: Broker, sitl_port: int, vehicle_id: str = "rover1", *extra: str,
          at_speedup: float | None = None) -> ServiceProcess:
    return start_service(tmp_path, f"udp:127.0.0.1:{sitl_port}", "--serve", "--mqtt", broker.url, "--vehicle-id",
                         vehicle_id, "--arm", *extra, speedup=at_speedup or speedup(), env=broker.env(vehicle_id))


def rover_sitl(tmp_path: Path, port: int, *extra: str, world: str) -> Any:
    """A SITL rover booting in HOLD, sending to the service's UDP port."""
    return run_sitl(tmp_path, *PARKED_AT_BOOT, "--out", f"udp:127.0.0.1:{port}", "--no-tcp", *extra, world=world,
                    speedup=speedup())


def topic(kind: str, vid: str = "rover1") -> str:
    return f"rover-iba/{vid}/{kind}"


async def ready_state(op: Operator, vid: str = "rover1", timeout_s: float = 30.0) -> dict[str, Any]:
    await op.wait_for(topic("online", vid), lambda d: d is True, timeout_s)
    h = await op.wait_for(topic("state", vid), lambda d: isinstance(d, dict) and d.get("ready"), timeout_s)
    return dict(h.doc)


GOAL_REFUSALS: list[tuple[bytes | dict[str, Any], str]] = [
    (b"x" * 1100, "payload of 1100 bytes is over the 1024-byte limit"),
    (b"\xff\xfe{}", "not UTF-8"),
    (b"{", "malformed JSON"),
    (b'{"id": "a", "x_m": NaN, "y_m": 0}', "malformed JSON"),
    (b'{"id": "a", "id": "b", "x_m": 1, "y_m": 2}', "malformed JSON"),
    (b"[1, 2]", "expected a JSON object"),
    ({"x_m": 1, "y_m": 2}, "id: expected"),
    ({"id": "a", "x_m": 1}, "expected x_m and y_m, or lat_deg and lon_deg"),
    ({"id": "a", "x_m": 1, "y_m": 2, "z_m": 3}, "unexpected field(s): 'z_m'"),
    ({"id": "a", "x_m": "1", "y_m": 2}, "x_m: expected a number"),
    ({"id": "a", "x_m": True, "y_m": 2}, "x_m: expected a number"),
    (b'{"id": "a", "x_m": 1e400, "y_m": 2}', "x_m: not finite"),
    ({"id": "a", "lat_deg": 95.0, "lon_deg": 0.0}, "lat_deg: out of range"),
    ({"id": "far", "x_m": 600.0, "y_m": 0.0}, "outside the geofence"),
]
COMMAND_REFUSALS: list[tuple[bytes | dict[str, Any], str]] = [
    ({"command": "dance"}, "command: expected one of"),
    ({"command": "stop", "speed": 1}, "unexpected field(s): 'speed'"),
    ({"id": "c1", "command": "resume"}, "no goal to resume"),
    (b"null", "expected a JSON object"),
]


def test_every_refusal_is_acked_with_its_reason_and_nothing_moves(tmp_path: Path) -> None:
    tlog = tmp_path / "run.tlog"
    port = free_udp_port()
    with run_broker(tmp_path) as broker, \
            rover_sitl(tmp_path, port, "--tlog", str(tlog), world="empty"):
        started: list[ServiceProcess] = []

        async def go() -> None:
            async with Operator(broker.login()) as op:
                # a goal left retained on the broker before the rover connects
                await op.send(topic("goal"), {"id": "kept", "x_m": 5.0, "y_m": 0.0}, retain=True)
                started.append(serve(tmp_path, broker, port))
                svc = started[0]
                state = await ready_state(op)
                assert set(STATE_FIELDS) <= set(state) and state["link_ok"] is True
                # the goal left on the broker reached the rover on subscribing, and was refused:
                # only a live request may move a rover
                retained = await op.wait_for(topic("ack"), lambda d: not d["accepted"], 5.0)
                assert retained.doc["reason"].startswith("retained goal refused"), retained.doc
                t = time.monotonic()
                await op.send(topic("goal"), b"", retain=True)  # clear it (the live rover refuses the empty one)
                await op.wait_for(topic("ack"), lambda d: d["reason"].startswith("malformed JSON"), 5.0, t)
                await asyncio.sleep(0.3)
                far_ll = {"id": "far-ll", "lat_deg": state["lat_deg"] + 0.01, "lon_deg": state["lon_deg"]}
                cases = [(topic("goal"), p, r) for p, r in GOAL_REFUSALS]
                cases.append((topic("goal"), far_ll, "outside the geofence: 1113 m"))
                cases += [(topic("command"), p, r) for p, r in COMMAND_REFUSALS]
                for where, payload, reason in cases:
                    n = len(op.on(topic("ack")))
                    await op.send(where, payload)
                    await op.wait_for(topic("ack"), lambda d, n=n: len(op.on(topic("ack"))) > n, 5.0)
                    ack = op.on(topic("ack"))[n]
                    assert len(op.on(topic("ack"))) == n + 1, "one ack per request"
                    assert ack["accepted"] is False and ack["reason"].startswith(reason), (payload, ack)
                    if isinstance(payload, dict) and payload.get("id") in ("far", "far-ll", "c1"):
                        assert ack["id"] == payload["id"]
                # more than a few goals a second: the rate limit answers before the geofence
                n = len(op.on(topic("ack")))
                for i in range(10):   # sent within well under a second: at most 3 + 2 pass the bucket
                    await op.send(topic("goal"), {"id": f"burst{i}", "x_m": 900.0, "y_m": 0.0})
                await op.wait_for(topic("ack"), lambda d: len(op.on(topic("ack"))) >= n + 10, 5.0)
                reasons = [a["reason"] for a in op.on(topic("ack"))[n:n + 10]]
                assert reasons.count("too many goals: rate limit") >= 3, reasons
                assert all(r.startswith(("outside the geofence", "too many goals")) for r in reasons)
                # a flood of goals does not push a stop out: every one is acked, and so is the stop
                n = len(op.on(topic("ack")))
                t_flood = time.monotonic()
                for i in range(200):
                    await op.send(topic("goal"), {"id": f"flood{i}", "x_m": 900.0, "y_m": 0.0})
                await op.send(topic("command"), {"id": "after-flood", "command": "stop"})
                flood_s = time.monotonic() - t_flood
                stop_ack = await op.wait_for(topic("ack"), lambda d: d.get("id") == "after-flood", 10.0)
                assert stop_ack.doc["accepted"] is True
                await asyncio.sleep(0.5)
                flood_acks = [a for a in op.on(topic("ack"))[n:] if str(a.get("id")).startswith("flood")]
                assert len(flood_acks) == 200, f"{len(flood_acks)} of 200 flood goals acked"
                passed = [a for a in flood_acks if a["reason"] != "too many goals: rate limit"]
                # the bucket (3, then 2 a second of wall time) refills while the service works
                # through the flood, which on a loaded machine lasts longer than the sending: bound
                # by when the last flood ack was heard, which is after the service handled it
                heard_s = max(h.t for h in op.heard if h.topic == topic("ack") and isinstance(h.doc, dict)
                              and str(h.doc.get("id")).startswith("flood"))
                span_s = max(flood_s, heard_s - t_flood)
                assert len(passed) <= 3 + 2 * (span_s + 0.1), (len(passed), flood_s, span_s)
                assert all(a["reason"].startswith("outside the geofence") for a in passed)
                # an accepted command that moves nothing
                await op.send(topic("command"), {"id": "c2", "command": "stop"})
                ack = (await op.wait_for(topic("ack"), lambda d: d.get("id") == "c2", 5.0)).doc
                assert ack == {"id": "c2", "accepted": True}
                t = time.monotonic()
                last = await op.wait_for(topic("state"), lambda d: isinstance(d, dict), 5.0, after=t)
                assert last.doc["goal"] is None and last.doc["mode"] != "GUIDED" and abs(last.doc["speed_mps"]) < 0.01
                assert svc.proc.poll() is None, svc.log()[-2000:]

        try:
            asyncio.run(go())
        finally:
            for svc in started:
                svc.stop()
    assert "refused so far" in started[0].log()
    sent = frames_from(tlog, 191)
    assert [m for m in sent if m.get_type() == "HEARTBEAT"]
    assert not [m for m in sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"], "a setpoint was sent"
    assert not [m for m in sent if m.get_type() == "COMMAND_LONG" and m.command in (176, 400)]


def test_goals_replace_commands_pause_and_every_topic_speaks(tmp_path: Path) -> None:
    port = free_udp_port()
    with run_broker(tmp_path) as broker, \
            rover_sitl(tmp_path, port, world="single-block"):
        svc = serve(tmp_path, broker, port)

        async def go() -> None:
            async with Operator(broker.login()) as op:
                await ready_state(op)
                await op.send(topic("goal"), {"id": "g1", "x_m": 0.0, "y_m": 40.0})
                assert (await op.wait_for(topic("ack"), lambda d: d.get("id") == "g1")).doc["accepted"] is True
                await op.wait_for(topic("event"), lambda d: d["event"] == "goal_accepted" and d["goal_id"] == "g1")
                moving = await op.wait_for(topic("state"), lambda d: d["speed_mps"] > 0.2, 20.0)
                assert moving.doc["mode"] == "GUIDED" and moving.doc["goal"]["id"] == "g1"
                # stop: zero speed, still GUIDED, goal kept; resume: moving again
                await op.send(topic("command"), {"id": "s", "command": "stop"})
                t = (await op.wait_for(topic("ack"), lambda d: d.get("id") == "s")).t
                stopped = await op.wait_for(topic("state"), lambda d: d["paused"] and d["speed_mps"] < 0.02, 5.0, t)
                assert stopped.t - t < 2.5  # braking from 0.44 m/s at 1 m/s^2, at x10, plus the state period
                assert stopped.doc["mode"] == "GUIDED" and stopped.doc["goal"]["id"] == "g1"
                await op.send(topic("command"), {"id": "r", "command": "resume"})
                t = (await op.wait_for(topic("ack"), lambda d: d.get("id") == "r")).t
                await op.wait_for(topic("state"), lambda d: not d["paused"] and d["speed_mps"] > 0.2, 10.0, t)
                # a new goal replaces g1: the world's goal, behind the block
                await op.send(topic("goal"), {"id": "g2", "x_m": 25.0, "y_m": 0.0})
                await op.wait_for(topic("event"), lambda d: d["event"] == "goal_accepted" and d["goal_id"] == "g2")
                reached = await op.wait_for(topic("event"), lambda d: d["event"] in ("reached", "unreachable"), 60.0)
                assert reached.doc["event"] == "reached" and reached.doc["goal_id"] == "g2", reached.doc
                events = op.on(topic("event"))
                assert any(e["event"] == "obstacle" and e["goal_id"] == "g2" for e in events), events
                assert not any(e["event"] == "reached" and e["goal_id"] == "g1" for e in events)
                _check_scans(op, [h for h in op.heard if h.topic == topic("scan")])
                done = await op.wait_for(topic("state"), lambda d: d["goal"] is None and d["mode"] == "HOLD", 5.0,
                                         reached.t)
                assert abs(done.doc["x_m"] - 25.0) < 0.5 and abs(done.doc["y_m"]) < 0.5
                # hold: drop the goal, HOLD
                t = time.monotonic()
                await op.send(topic("goal"), {"id": "g3", "x_m": 25.0, "y_m": -20.0})
                await op.wait_for(topic("state"), lambda d: d["goal"]["id"] == "g3" and d["speed_mps"] > 0.2, 20.0, t)
                await op.send(topic("command"), {"id": "h", "command": "hold"})
                t = (await op.wait_for(topic("ack"), lambda d: d.get("id") == "h")).t
                held = await op.wait_for(topic("state"), lambda d: d["mode"] == "HOLD" and d["goal"] is None, 5.0, t)
                assert held.doc["planner_mode"] == "idle"
                # a clean shutdown says online = false itself (retained)
                svc.proc.send_signal(signal.SIGTERM)
                await op.wait_for(topic("online"), lambda d: d is False, 10.0)

        try:
            asyncio.run(go())
            assert svc.wait(10) == 130
        finally:
            svc.stop()

        async def late_joiner() -> None:  # what the broker kept for someone who connects later
            async with Operator(broker.login(), "late") as op:
                await asyncio.sleep(0.5)
                online = [h.doc for h in op.heard if h.topic == topic("online") and h.retain]
                assert online and set(online) == {False}
                states = [h.doc for h in op.heard if h.topic == topic("state") and h.retain]
                assert states and states[-1]["ready"] is False
        asyncio.run(late_joiner())


def _check_scans(op: Operator, scans: list[Any]) -> None:
    """The scan topic as heard: never retained, never faster than 2 Hz of wall time (its t_s is
    the service's clock, speedup() times faster), within its byte limit, and its points on the
    single-block world's block or boundary."""
    world = load_world(ROOT / "configs/worlds/single-block.toml")
    assert len(scans) > 10 and not any(h.retain for h in scans)
    times = [h.doc["t_s"] for h in scans]
    assert all(b - a >= 0.5 * speedup() - 0.01 for a, b in itertools.pairwise(times)), times
    assert all(len(json.dumps(h.doc, separators=(",", ":"))) <= SCAN_MAX_BYTES for h in scans)
    points = [p for h in scans for p in h.doc["points"]]
    assert len(points) > 100
    # on the surface but for the 5-degree beam width and the rover turning between a reading and
    # the pose nearest it (the lidar reads at 10 Hz): most within 0.3 m, all within 1.5 m (0.39-
    # 0.61 m measured under load; placed with the newest pose instead, 1.25 m); a frame mistake
    # would put nearly all of them metres away
    d = sorted(world.solids.surface_distance(n, e) for n, e in points)
    assert d[int(0.9 * len(d))] < 0.3 and d[-1] < 1.5, d[-20:]


def test_a_broker_restart_mid_run_never_stops_or_moves_the_rover_and_nothing_is_lost(tmp_path: Path) -> None:
    port = free_udp_port()
    traj = tmp_path / "traj.csv"
    with run_broker(tmp_path) as broker, \
            rover_sitl(tmp_path, port, "--trajectory", str(traj), world="single-block"):
        svc = serve(tmp_path, broker, port)
        try:
            async def before() -> None:
                async with Operator(broker.login()) as op:
                    await ready_state(op)
                    await op.send(topic("goal"), {"id": "g1", "x_m": 25.0, "y_m": 0.0})
                    await op.wait_for(topic("ack"), lambda d: d.get("id") == "g1" and d["accepted"])
                    await op.wait_for(topic("state"), lambda d: d["speed_mps"] > 0.2, 20.0)
            asyncio.run(before())
            broker.stop(hard=True)
            deadline = time.monotonic() + wall_limit_s(150.0, speedup())   # sim-s: single-block offline 28.4 m, 65 s
            while "goal reached" not in svc.log() and time.monotonic() < deadline:
                time.sleep(0.2)
            assert "goal reached" in svc.log(), svc.log()[-3000:]   # it drove on without the broker
            assert "MQTT: lost" in svc.log()
            broker.start()

            async def after() -> None:
                async with Operator(broker.login(), "after") as op:
                    reached = await op.wait_for(topic("event"), lambda d: d["event"] == "reached", 30.0)
                    assert reached.doc["goal_id"] == "g1"   # kept while the broker was away
                    await op.wait_for(topic("online"), lambda d: d is True, 10.0)
                    fresh = await op.wait_for(topic("state"), lambda d: d["goal"] is None, 10.0)
                    assert fresh.doc["mode"] == "HOLD" and fresh.doc["link_ok"] is True
                    os_kill(svc)  # no goodbye: the broker publishes the last will
                    await op.wait_for(topic("online"), lambda d: d is False, 30.0)
            asyncio.run(after())
        finally:
            svc.stop()
    rows = list(csv.DictReader(traj.open()))
    assert len(rows) > 10 and all(r["collided"] == "0" for r in rows)


def os_kill(svc: ServiceProcess) -> None:
    svc.proc.send_signal(signal.SIGKILL)
    svc.proc.wait(5)


@need_mosquitto
def test_the_broker_config_authenticates_and_keeps_rovers_to_their_own_topics(tmp_path: Path) -> None:
    with run_broker(tmp_path) as broker:
        async def go() -> None:
            for who, password in ((None, None), ("rover1", "wrong")):
                with pytest.raises(aiomqtt.MqttError):
                    async with Operator(broker.login(who, password)):
                        pass
            async with Operator(broker.login()) as op, Operator(broker.login("rover1"), "r1") as r1, \
                    Operator(broker.login("rover2"), "r2") as r2:
                await r1.send(topic("state", "rover1"), {"who": "rover1"})
                await r1.send(topic("state", "rover2"), {"who": "forged"})     # another rover's topic
                await r1.send(topic("goal", "rover1"), {"id": "self", "x_m": 1, "y_m": 1})  # a rover writing goals
                await op.send(topic("goal", "rover1"), {"id": "op", "x_m": 1.0, "y_m": 2.0})
                await op.wait_for(topic("state", "rover1"), lambda d: d == {"who": "rover1"}, 5.0)
                got = await r1.wait_for(topic("goal", "rover1"), lambda d: True, 5.0)
                assert got.doc["id"] == "op"
                await asyncio.sleep(0.5)
                assert topic("state", "rover2") not in {h.topic for h in op.heard}
                assert [d["id"] for d in op.on(topic("goal", "rover1"))] == ["op"]
                assert not r2.heard, [h.topic for h in r2.heard]   # rover2 reads none of rover1's traffic
                assert not [h for h in r1.heard if h.topic != topic("goal", "rover1")]
                # over the broker's packet limit: dropped, and the sender is disconnected
                with contextlib.suppress(aiomqtt.MqttError):
                    await op.send(topic("goal", "rover1"), b"x" * 4096)
                    await asyncio.sleep(0.5)
                assert len(r1.on(topic("goal", "rover1"))) == 1
        asyncio.run(go())
    log = broker.log()
    assert log.count("disconnected, not authorised") == 2
    assert "Denied PUBLISH" in log and "'rover-iba/rover2/state'" in log and "'rover-iba/rover1/goal'" in log
    assert "disconnected due to oversize packet" in log


def test_three_rovers_reach_their_goals_through_the_broker(tmp_path: Path) -> None:
    worlds = {"rover1": ("empty", "12.0,-4.5"), "rover2": ("single-block", "25.0,0.0"),
              "rover3": ("two-blocks", "20.0,3.0")}
    with run_broker(tmp_path) as broker, contextlib.ExitStack() as stack:
        services = {}
        for vid, (world, _) in worlds.items():
            port = free_udp_port()
            stack.enter_context(rover_sitl(tmp_path, port, world=world))
            services[vid] = serve(tmp_path, broker, port, vid)
            stack.callback(services[vid].stop)
        fleet_env = broker.env("operator")

        def fleet(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
            import os
            return subprocess.run([sys.executable, "-m", "rover_iba.fleet", "--mqtt", broker.url, *args], cwd=ROOT,
                                  capture_output=True, text=True, timeout=timeout_s, env={**os.environ, **fleet_env})

        async def wait_ready() -> None:
            async with Operator(broker.login()) as op:
                for vid in worlds:
                    await ready_state(op, vid, 60.0)
        asyncio.run(wait_ready())
        for vid, (_, target) in worlds.items():
            r = fleet("goal", vid, target, "--id", f"goal-{vid}")
            assert r.returncode == 0 and f"{vid} accepted goal goal-{vid}" in r.stdout, r.stderr
        # the last one waits for its outcome through the fleet tool itself
        r = fleet("goal", "rover3", "20.0,3.0", "--id", "goal-rover3", "--wait", "90", timeout_s=120)
        assert r.returncode == 0 and "goal goal-rover3 reached" in r.stdout, (r.stdout, r.stderr)

        async def all_reached() -> None:
            async with Operator(broker.login()) as op:
                for vid, (_, target) in worlds.items():
                    n, e = (float(v) for v in target.split(","))
                    st = await op.wait_for(topic("state", vid), lambda d, n=n, e=e: d["goal"] is None
                                           and d["mode"] == "HOLD" and abs(d["x_m"] - n) < 0.5
                                           and abs(d["y_m"] - e) < 0.5, 90.0)
                    assert st.doc["link_ok"]
        asyncio.run(all_reached())
        table = fleet("watch", "--for", "1.5")
        assert table.returncode == 0
        last_table = table.stdout.strip().split("\n\n")[-1]   # the last redraw
        lines = [ln for ln in last_table.splitlines() if ln.startswith("rover")]
        assert {ln.split()[0] for ln in lines} >= {"rover1", "rover2", "rover3"}, table.stdout
        assert all(" HOLD " in ln for ln in lines if ln.split()[0] in worlds), table.stdout
        # refused goals come back as exit 1 with the reason; an unknown rover as exit 3
        r = fleet("goal", "rover1", "900,0")
        assert r.returncode == 1 and "outside the geofence" in r.stderr
        r = fleet("--ack-timeout", "1.5", "command", "rover9", "stop", timeout_s=30)
        assert r.returncode == 3 and "no ack" in r.stderr
    for vid, svc in services.items():
        assert "goal reached" in svc.log(), (vid, svc.log()[-2000:])


def _make_ca(where: Path, name: str) -> tuple[Path, Path]:
    key, cert = where / f"{name}-ca.key", where / f"{name}-ca.crt"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj",
                    f"/CN={name} test CA", "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
    return key, cert


def _server_cert(where: Path, ca_key: Path, ca_cert: Path) -> tuple[Path, Path]:
    key, csr, cert, ext = (where / n for n in ("broker.key", "broker.csr", "broker.crt", "san.ext"))
    ext.write_text("subjectAltName = IP:127.0.0.1\n")
    subprocess.run(["openssl", "req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1", "-keyout", str(key),
                    "-out", str(csr)], check=True, capture_output=True)
    subprocess.run(["openssl", "x509", "-req", "-in", str(csr), "-CA", str(ca_cert), "-CAkey", str(ca_key),
                    "-CAcreateserial", "-days", "2", "-extfile", str(ext), "-out", str(cert)], check=True,
                   capture_output=True)
    key.chmod(0o644)
    return key, cert


@need_mosquitto
def test_mqtts_with_the_right_ca_connects_and_a_wrong_ca_is_refused(tmp_path: Path) -> None:
    """The password travels only inside TLS: the service verifies the broker's certificate."""
    ca_key, ca_cert = _make_ca(tmp_path, "fleet")
    _, other_ca = _make_ca(tmp_path, "other")
    key, cert = _server_cert(tmp_path, ca_key, ca_cert)
    broker = Broker(tmp_path, tls=(ca_cert, cert, key))
    broker.start()
    services = []
    try:
        for name, ca in (("good", ca_cert), ("bad", other_ca)):
            (tmp_path / f"{name}.password").write_text(broker.passwords["rover1"] + "\n")
            config = tmp_path / f"{name}.toml"
            config.write_text(f'[sensors]\nlayout = "{ROOT}/configs/sensors/lidar72.toml"\n[mqtt]\n'
                              f'url = "mqtts://127.0.0.1:{broker.tls_port}"\nvehicle_id = "rover1"\n'
                              f'username = "rover1"\npassword_file = "{name}.password"\nca_file = "{ca}"\n')
            # no autopilot on this port: the bridge connects while the service waits for one
            services.append(start_service(tmp_path, f"udp:127.0.0.1:{free_udp_port()}", "--serve", "--config",
                                          str(config)))
            if name == "good":
                async def online() -> None:
                    async with Operator(broker.login()) as op:
                        await op.wait_for(topic("online"), lambda d: d is True, 15.0)
                        await op.wait_for(topic("state"), lambda d: d["ready"] is False and d["link_ok"] is False)
                asyncio.run(online())
        deadline = time.monotonic() + 15
        while "certificate verify failed" not in services[1].log() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert "certificate verify failed" in services[1].log(), services[1].log()[-2000:]
        assert "MQTT: connected" in services[0].log() and "MQTT: connected" not in services[1].log()
        for svc in services:
            assert broker.passwords["rover1"] not in svc.log()
    finally:
        for svc in services:
            svc.stop()
        broker.stop()
