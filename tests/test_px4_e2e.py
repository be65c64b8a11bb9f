"""The service against PX4's own SITL (SIH, the Ackermann rover), the world attached.

Skipped with a one-line reason unless ``PX4_SITL`` names a PX4 build laid out as
``../shared/px4/`` (or that folder exists beside the checkout). Each PX4 runs in its own working
directory and ``-i`` instance on loopback ports chosen by ``sitl/rigs/px4.py``, never PX4's fixed
14540/14580, so two can run at once. ``rover-iba-sitl --attach`` reads PX4's
HIL_STATE_QUATERNION (SIH's truth) and sends the world's lidar straight to the service's port.
Ground truth is the attached sensors' trajectory: a body overlap there fails the test whatever
the service reported. The pilot is a ground station driven through MAVSDK on PX4's GCS link
(docs/px4.md says why the service itself keeps pymavlink). ``make px4-e2e`` runs this file alone.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import time
from contextlib import aclosing
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from rover_iba.autopilot import px4 as p
from rover_iba.world import load_world
from sitl.rigs.px4 import ENV, Px4Process, find_px4, start_px4
from tests.ardupilot_process import collided_rows, ekf_goal
from tests.conftest import CAR_TOML, LIDAR72, WORLDS
from tests.known_misses import known_miss
from tests.relay import SETPOINTS_IN_FLIGHT, Relay
from tests.sitl_process import start_service
from tests.timing import measured_once

ROOT = Path(__file__).resolve().parent.parent


def _find() -> tuple[Any, str]:
    if os.environ.get(ENV):
        return find_px4()
    for cand in (ROOT.parent / "shared" / "px4", ROOT.parent.parent / "shared" / "px4"):
        if (cand / "bin" / "px4").is_file():
            return find_px4({ENV: str(cand)})
    return find_px4({})


BUILD, WHY_NOT = _find()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(BUILD is None, reason=f"genuine PX4 SITL: {WHY_NOT}")]
NOMINAL = 3.0   # PX4_SIM_SPEED_FACTOR and the service's clock; 2.7x achieved at load 6 (docs/px4.md)


speedup = measured_once(NOMINAL)


SIH_SENSORS_LOST = "Preflight Fail: No valid data from"


def _xfail_if_sih_failed_safe(px4: Px4Process, service_log: str) -> None:
    """An xfail where the service stopped because PX4 left OFFBOARD for a mode of its own choice
    (not the AUTO.LOITER the test's pilot asks for) and PX4 said its simulated barometer or
    compass had stopped (SIH starved of CPU, seen in a fresh-clone CI run, 2026-12-25: "No valid
    data from Baro 0 / Compass 0", a failsafe, ALTCTL): such a run says nothing about the
    service. Anything else: nothing, and the caller's failure stands."""
    if "pilot took control" not in service_log or "pilot took control (mode AUTO.LOITER)" in service_log:
        return
    lines = [line.strip() for line in px4.log().splitlines() if SIH_SENSORS_LOST in line]
    if lines:
        pytest.xfail(f"PX4's SIH lost its own simulated sensors ({lines[0]}) and failed safe: the "
                     "simulator under load, not the service (docs/px4.md)")


def _start(tmp_path: Path, world: str, vehicle: Path | None = None) -> Px4Process:
    """PX4 at ``world``'s start with the world attached; ``vehicle``: the body the sensors carry."""
    assert BUILD is not None
    w = load_world(WORLDS / f"{world}.toml")
    return start_px4(BUILD, w, speedup=speedup(), workdir=tmp_path / "px4", world_path=WORLDS / f"{world}.toml",
                     trajectory=tmp_path / "truth.csv", attach_stats=tmp_path / "attach.json", sensors=LIDAR72,
                     vehicle=vehicle)


def _ground_station(px4: Px4Process) -> Any:
    """A pymavlink ground station (255/190) on PX4's ground-station link."""
    from pymavlink import mavutil

    os.environ.setdefault("MAVLINK20", "1")
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{px4.gcs_port}", source_system=255, source_component=190)


WATCH_S = 15.0    # how long (PX4's clock) the rover is watched after the kill
BRAKED_S = 10.0   # below 0.1 m/s within this long after PX4 leaves OFFBOARD
ROLLED_M = 3.0    # at most this far travelled in the watch after leaving OFFBOARD


def _position_at_10_hz(gcs: Any, px4: Px4Process) -> None:
    """LOCAL_POSITION_NED every 100 ms of PX4's clock on the ground-station link (PX4's default
    there is 1 Hz), asked once PX4 has been heard (a ``udpin`` link sends nowhere before)."""
    assert gcs.wait_heartbeat(timeout=30.0) is not None, "no HEARTBEAT from PX4 on its ground-station link"
    for _ in range(3):   # asked again if no ACCEPTED came back (a lost datagram)
        gcs.mav.command_long_send(px4.system_id, 1, p.M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  p.M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            ours = ((gcs.source_system, gcs.source_component), (0, 0))   # not the service's ack
            if (ack is not None and ack.command == p.M.MAV_CMD_SET_MESSAGE_INTERVAL
                    and (ack.target_system, ack.target_component) in ours):
                assert ack.result == p.M.MAV_RESULT_ACCEPTED, f"PX4 refused a 10 Hz LOCAL_POSITION_NED: {ack}"
                return
    raise AssertionError("PX4 never answered SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED")


PX4_WORLDS = {   # world -> what was measured with the car config (configs/rover-car.toml, x3; docs/px4.md)
    "paper": "2026-12-17, 3 runs: boxed in nose-on at block A twice (no reversing under OFFBOARD; PX4's "
             "heading about 9 degrees off SIH's truth on the way), then unreachable, nothing touched; once, "
             "standing there, SIH's rover crept 0.38 m into the block under zero setpoints (docs/px4.md)",
    "u-trap": "2026-12-17, 1 run: SIH's state diverged (position 1.4e7 m) after 90 s simulated (docs/px4.md)",
    "clutter": "2026-12-17, 1 run: 46.7 m in, boxed in nose-on, SIH's rover crept into the block while "
               "stopped (contact after 15 s standing), then unreachable (docs/px4.md)",
}


@pytest.mark.parametrize("world", [pytest.param(w, marks=known_miss(why)) for w, why in PX4_WORLDS.items()])
def test_a_public_world_is_driven_on_genuine_px4_with_the_car_config_and_nothing_touched(tmp_path: Path,
                                                                                          world: str) -> None:
    """The offline outcome with the car config (planned without reversing, as on PX4) and no
    ground-truth contact; reached: a path at least the straight line."""
    from rover_iba.bench.runner import run_episode
    from rover_iba.config import load_rover_config

    w = load_world(WORLDS / f"{world}.toml")
    wall0 = time.monotonic()
    px4 = _start(tmp_path, world, CAR_TOML)
    try:
        svc = start_service(tmp_path, f"udp:127.0.0.1:{px4.service_port}", "--autopilot", "px4",
                            "--target-system", str(px4.system_id), "--goal", ekf_goal(w), "--arm",
                            "--config", str(CAR_TOML), "--stats", str(tmp_path / "stats.json"), speedup=speedup())
        try:
            code = svc.wait(300)
        finally:
            svc.stop()
    finally:
        px4.stop()
    wall = time.monotonic() - wall0
    log = svc.log()
    attach = json.loads((tmp_path / "attach.json").read_text()) if (tmp_path / "attach.json").exists() else {}
    assert attach.get("pose_source") == "hil_state_quaternion", attach
    assert collided_rows(tmp_path / "truth.csv") == 0 and attach.get("collisions") == 0, attach
    assert "PX4: COM_OF_LOSS_T 1" in log and "planning without reversing" in log, log[-3000:]
    config = load_rover_config(CAR_TOML, LIDAR72)
    offline = run_episode(w, config.planner.name, replace(config, vehicle=p.Px4Rover().drivable(config.vehicle)),
                          record=False)
    exits = {"reached": 0, "unreachable": 3}
    assert offline.outcome in exits, f"offline: {offline.outcome} ({offline.note})"
    assert code == exits[offline.outcome], f"exit {code} after {wall:.0f} s\n{log[-3000:]}"
    if offline.outcome == "reached":
        stats = json.loads((tmp_path / "stats.json").read_text())
        assert stats["path_length_m"] >= w.start.point.distance_to(w.goal) - 0.3


async def _pilot_takes_over(gcs_port: int, timeout_s: float) -> tuple[str, float]:
    """MAVSDK as the pilot's ground station: wait for OFFBOARD and armed, let it drive, then
    HOLD (PX4's AUTO.LOITER). Returns the mode MAVSDK saw and when the HOLD was asked."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{gcs_port}")
        system = await mavsdk.first_autopilot(timeout_s=30.0)
        assert system is not None, "MAVSDK discovered no PX4"
        telemetry, action = TelemetryAsync(system), ActionAsync(system)

        async def offboard_and_armed() -> None:
            async with aclosing(telemetry.subscribe_flight_mode()) as modes:
                async for mode in modes:
                    if mode is FlightMode.OFFBOARD and await telemetry.armed():
                        return

        await asyncio.wait_for(offboard_and_armed(), timeout_s)
        await asyncio.sleep(3.0)               # driving for a while
        asked = time.time()   # the relay's clock (CLOCK_REALTIME)
        await action.hold()
        await asyncio.sleep(1.0)
        return FlightMode(await telemetry.flight_mode()).name, asked


def test_a_pilot_leaving_offboard_ends_the_run_and_no_setpoint_follows(tmp_path: Path) -> None:
    pytest.importorskip("mavsdk")
    w = load_world(WORLDS / "paper.toml")
    px4 = _start(tmp_path, "paper")
    relay = Relay(px4.service_port, ("127.0.0.1", px4.px4_service_port))
    try:
        svc = start_service(tmp_path, f"udp:127.0.0.1:{relay.service_port}", "--autopilot", "px4",
                            "--target-system", str(px4.system_id), "--goal", ekf_goal(w), "--arm", speedup=speedup())
        try:
            mode, asked = asyncio.run(asyncio.wait_for(_pilot_takes_over(px4.gcs_port, 60.0), 90.0))
            code = svc.wait(30)
            time.sleep(1.0)                     # anything the service still sent would arrive by now
        except (AssertionError, TimeoutError):
            _xfail_if_sih_failed_safe(px4, svc.log())
            raise
        finally:
            svc.stop()
    finally:
        relay.close()
        px4.stop()
    log = svc.log()
    _xfail_if_sih_failed_safe(px4, log)
    assert code == 5, log[-3000:]
    assert "pilot took control (mode AUTO.LOITER)" in log, log[-3000:]
    assert mode == "HOLD", mode                     # MAVSDK's name for AUTO.LOITER
    # PX4 forwards the ground station's own HEARTBEATs on this link (-f): the autopilot's only
    heartbeats = [(p_.forwarded_s, p_.msg, p_.delivered_s) for p_ in relay.from_outer
                  if p_.source_port == px4.px4_service_port
                  and p_.msg.get_type() == "HEARTBEAT"
                  and (p_.msg.get_srcSystem(), p_.msg.get_srcComponent()) == (px4.system_id, 1)]
    offboard = [t for t, m, _ in heartbeats if m.custom_mode == p.OFFBOARD]
    assert offboard, "PX4 never reported OFFBOARD"
    left, delivered = next((t, d) for t, m, d in heartbeats if t > offboard[0] and m.custom_mode != p.OFFBOARD)
    seq = [(round(t - asked, 2), p.mode_name(m.custom_mode), m.get_srcSystem(), m.get_srcComponent(), m.type)
           for t, m, _ in heartbeats]
    assert left >= asked - 0.1, seq
    setpoints = [p_.arrived_s for p_ in relay.from_service if p_.msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert setpoints and setpoints[0] < left
    # counted from the moment PX4's non-OFFBOARD heartbeat was in the service's socket (the relay's
    # send had returned), by the kernel's stamps (tests/relay.py SETPOINTS_IN_FLIGHT); those
    # during the relay's own send are reported
    late = [t for t in setpoints if t > delivered]
    modes = [p_ for p_ in relay.service_sent_after(left, "COMMAND_LONG") if p_.msg.command == 176]
    assert relay.unstamped == 0, "the kernel gave no receive stamps"
    assert len(late) <= SETPOINTS_IN_FLIGHT, \
        f"{len(late)} setpoints after PX4 left OFFBOARD (arrivals from the relay's send, s: " \
        f"{[round(t - left, 4) for t in setpoints if t > left]}; its send took {delivered - left:.4f} s)"
    assert not modes, "the service asked for a mode after the pilot took the rover"
    before = [t for t in setpoints if t <= left]
    print(f"PX4 left OFFBOARD {left - asked:.2f} s after the HOLD was asked; last setpoint {before[-1] - left:+.3f} s; "
          f"setpoint gap max {max(b - a for a, b in itertools.pairwise(before)):.3f} s")


def test_a_killed_service_leaves_the_rover_to_px4s_own_failsafe(tmp_path: Path) -> None:
    """SIGKILL while driving: PX4 leaves OFFBOARD once COM_OF_LOSS_T has passed without a
    setpoint and brakes (COM_OBL_RC_ACT 0, Position mode), seen from its ground-station link."""
    w = load_world(WORLDS / "paper.toml")
    px4 = _start(tmp_path, "paper")
    gcs = _ground_station(px4)
    try:
        svc = start_service(tmp_path, f"udp:127.0.0.1:{px4.service_port}", "--autopilot", "px4",
                            "--target-system", str(px4.system_id), "--goal", ekf_goal(w), "--arm", speedup=speedup())
        try:
            speed, clock_ms, mode = 0.0, 0, None
            _position_at_10_hz(gcs, px4)

            def before_kill(m: Any) -> None:
                nonlocal speed, clock_ms, mode
                if m.get_type() == "LOCAL_POSITION_NED":
                    speed, clock_ms = (m.vx ** 2 + m.vy ** 2) ** 0.5, m.time_boot_ms
                elif (m.get_srcSystem(), m.get_srcComponent()) == (px4.system_id, 1):
                    mode = m.custom_mode               # the autopilot's own HEARTBEAT, not a forwarded one

            deadline = time.monotonic() + 60.0
            while (speed < 0.3 or mode != p.OFFBOARD) and time.monotonic() < deadline:   # OFFBOARD and moving
                m = gcs.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=0.5)
                if m is not None:
                    before_kill(m)
            assert speed >= 0.3 and mode == p.OFFBOARD, svc.log()[-3000:]
            for _ in range(100_000):                   # what PX4 sent before the kill
                m = gcs.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=False)
                if m is None:
                    break
                before_kill(m)
            assert mode == p.OFFBOARD, f"PX4 left OFFBOARD ({p.mode_name(mode or 0)}) before the kill"
            os.kill(svc.proc.pid, 9)
            killed_ms, left, texts = clock_ms, None, []
            track: list[tuple[float, float, float, float]] = []     # PX4's clock (s from the kill), n, e, speed
            deadline = time.monotonic() + 90.0
            while time.monotonic() < deadline and (not track or track[-1][0] < WATCH_S):
                m = gcs.recv_match(blocking=True, timeout=0.5)
                if m is None:
                    continue
                kind = m.get_type()
                if kind == "STATUSTEXT":
                    texts.append(m.text)
                elif kind == "HEARTBEAT" and m.get_srcSystem() == px4.system_id and m.get_srcComponent() == 1:
                    if left is None and m.custom_mode != p.OFFBOARD:
                        left = ((clock_ms - killed_ms) / 1000.0, p.mode_name(m.custom_mode))
                elif kind == "LOCAL_POSITION_NED":
                    clock_ms = m.time_boot_ms
                    track.append(((clock_ms - killed_ms) / 1000.0, m.x, m.y, (m.vx ** 2 + m.vy ** 2) ** 0.5))
        finally:
            svc.stop()
    finally:
        gcs.close()
        px4.stop()
    # Every time here is on PX4's own clock (LOCAL_POSITION_NED.time_boot_ms, simulated seconds)
    # from the last position PX4 sent before the kill: neither SIH running below its nominal
    # speed-up on a loaded machine nor this reader falling behind PX4's stream moves it. (A
    # wall-clock bound failed beside two CPU hogs, 2026-12-25: at rest 10.1 s wall after POSCTL.)
    assert left is not None, texts
    # COM_OF_LOSS_T (1 s) and PX4's 1 Hz HEARTBEAT, with a second to spare
    assert left[0] < 3.0 and left[1] != "OFFBOARD", (left, texts)
    after = [row for row in track if row[0] >= left[0]]
    assert after and after[-1][0] >= WATCH_S - 1.0, f"PX4's clock reached {track[-1][0] if track else 0:.1f} s"
    stopped = next((t for t, _, _, v in after if v < 0.1), None)
    rolled_m = sum(math.dist(a[1:3], b[1:3]) for a, b in itertools.pairwise(after))
    # PX4's Position mode after the failsafe brakes, and then SIH's rover may drift at 0.1-0.3 m/s
    # for seconds. Measured here, 2026-12-25, 6 runs (3 beside two CPU hogs): below 0.1 m/s
    # 0.0-5.3 s after the switch, 0.90-1.24 m rolled in the 13-14 s after it.
    assert stopped is not None and stopped < left[0] + BRAKED_S, (left, stopped, texts)
    assert rolled_m < ROLLED_M, (left, rolled_m)
    print(f"killed at {speed:.2f} m/s: PX4 in {left[1]} {left[0]:.1f} s later (PX4's clock), below 0.1 m/s "
          f"{stopped:.1f} s after the kill, {rolled_m:.2f} m rolled in the {WATCH_S - left[0]:.1f} s after the "
          f"switch; {[t for t in texts if 'ailsafe' in t]}")


def test_serving_one_mqtt_goal_on_genuine_px4(tmp_path: Path) -> None:
    """``--serve --mqtt`` on PX4: the pilot parks the rover in AUTO.LOITER (PX4's Hold) from the
    ground-station link, an operator's goal (8 m ahead, 3 m to the right: a turn) goes through the
    broker, the car drives it in OFFBOARD and reports it reached. The open field keeps this test
    about serving: the planner on PX4 is the paper test's (a single block measured a false
    "unreachable", boxed in nose-on, and SIH's creep in Hold then touched it: docs/px4.md)."""
    from tests.broker_process import run_broker, serve_one_goal

    with run_broker(tmp_path) as broker:
        px4 = _start(tmp_path, "empty", CAR_TOML)
        gcs = _ground_station(px4)
        try:
            svc = start_service(tmp_path, f"udp:127.0.0.1:{px4.service_port}", "--autopilot", "px4",
                                "--target-system", str(px4.system_id), "--config", str(CAR_TOML), "--serve",
                                "--mqtt", broker.url, "--vehicle-id", "rover1", "--arm", speedup=speedup(),
                                env=broker.env("rover1"))

            def hand_over() -> None:
                for _ in range(100_000):                 # what PX4 sent before we asked
                    if gcs.recv_match(blocking=False) is None:
                        break
                main, sub = p.main_sub(p.AUTO_LOITER)
                deadline = time.monotonic() + 20.0
                while time.monotonic() < deadline:
                    gcs.mav.command_long_send(px4.system_id, 1, p.M.MAV_CMD_DO_SET_MODE, 0,
                                              p.M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, 0, 0, 0, 0)
                    m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0)
                    if (m is not None and m.get_srcSystem() == px4.system_id and m.get_srcComponent() == 1
                            and m.custom_mode == p.AUTO_LOITER):
                        return
                raise AssertionError("PX4 did not take AUTO.LOITER from the ground station")
            try:
                asyncio.run(serve_one_goal(broker, 8.0, 3.0, hand_over, "AUTO.LOITER"))
            except AssertionError:
                _xfail_if_sih_failed_safe(px4, svc.log())   # the service stopped, as it must
                raise
            finally:
                svc.stop()
        finally:
            gcs.close()
            px4.stop()
    attach = json.loads((tmp_path / "attach.json").read_text())
    assert attach["collisions"] == 0 and collided_rows(tmp_path / "truth.csv") == 0, attach
    log = svc.log()
    assert "PX4: COM_OF_LOSS_T 1" in log and "planning without reversing" in log, log[-2000:]
