"""The companion service and the SITL as real processes over loopback: the product end to end."""

from __future__ import annotations

import csv
import json
import re
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from rover_iba.bench.runner import run_episode
from rover_iba.config import load_rover_config
from rover_iba.world import load_world
from tests.conftest import ARDUPILOT8, LIDAR72, ROVER_TOML, WORLDS
from tests.figures import record_figure
from tests.relay import SETPOINTS_IN_FLIGHT
from tests.sitl_process import Client, frames_from, free_udp_port, run_sitl, sim_stamped, start_service
from tests.timing import speedup_for

M = mavutil.mavlink
pytestmark = pytest.mark.slow
# nominal speed-ups, on an idle machine; each test scales them by the CPU share it gets (tests/timing.py)
SPEEDUP = 5.0
FAST = 10.0   # for runs that test outcomes and paths, not sub-second timing
# the bundled SITL's outcome check; ArduPilot's own SITL runs six worlds x both layouts
# (tests/test_ardupilot_e2e.py), so this layer keeps three, in two batches of at most two at
# once; the second is beyond make test's budget (make test-rest, and .ci/run after make test)
CASES = [("paper", LIDAR72), ("u-trap", LIDAR72), ("paper", ARDUPILOT8)]
BATCHES = [pytest.param(CASES[:2], id="lidar72"),
           pytest.param(CASES[2:], id="ardupilot8", marks=pytest.mark.beyond_budget)]
EXIT = {"reached": 0, "unreachable": 3}


def goal_arg(world: str) -> str:
    g = load_world(WORLDS / f"{world}.toml").goal
    return f"{g.x_m},{g.y_m}"


def collided(trajectory: Path) -> list[dict[str, str]]:
    return [r for r in csv.DictReader(trajectory.open()) if r["collided"] != "0"]


def _drive_batch(tmp_path: Path, cases: list[tuple[str, Path]]) -> list[tuple[str, Path, Any, Path, Path, int]]:
    """Several cases at once, each its own SITL and service on its own ports, at the speed-up the
    machine gives now."""
    from contextlib import ExitStack
    fast = speedup_for(FAST, runs=len(cases))
    runs = []
    with ExitStack() as stack:
        for world, sensors in cases:
            port = free_udp_port()
            traj = tmp_path / f"{world}-{sensors.stem}.csv"
            stack.enter_context(run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{port}", "--no-tcp", "--sensors",
                                         str(sensors), "--trajectory", str(traj), "--lidar-hz", "20",
                                         world=world, speedup=fast))
            stats = tmp_path / f"{world}-{sensors.stem}.json"
            svc = start_service(tmp_path, f"udp:127.0.0.1:{port}", "--goal", goal_arg(world), "--arm",
                                "--stats", str(stats), speedup=fast)
            stack.callback(svc.stop)  # every service ends, even if a wait below fails
            runs.append((world, sensors, svc, traj, stats))
        return [(w, sn, svc, traj, st, svc.wait(600)) for w, sn, svc, traj, st in runs]


@pytest.mark.parametrize("batch", BATCHES)
def test_service_gives_the_offline_outcome_on_the_public_worlds(tmp_path: Path, batch: list[tuple[str, Path]]) -> None:
    """At most two at a time, so two cores are not oversubscribed by the test itself. Whatever
    the machine did meanwhile (stale data, stalls: the service stops for them), the outcome, the
    path and the ground truth must be the offline run's."""
    runs = _drive_batch(tmp_path, batch)
    for world, sensors, svc, traj, stats, code in runs:
        offline = run_episode(load_world(WORLDS / f"{world}.toml"), "iba", load_rover_config(ROVER_TOML, sensors),
                              record=False)
        st = json.loads(stats.read_text()) if stats.exists() else {}
        record_figure("service", "bundled outcome", world=world, sensors=sensors.stem, exit=code,
                      contact=collided(traj), offline_outcome=offline.outcome,
                      offline_path_m=round(offline.path_length_m, 2), path_m=st.get("path_length_m"),
                      time_s=st.get("time_s"), offline_time_s=round(offline.time_s, 1))
        assert code == EXIT[offline.outcome], (world, sensors.stem, svc.log()[-2000:])
        assert not collided(traj), (world, sensors.stem)
        assert st["outcome"] == offline.outcome
        if offline.outcome == "reached":
            assert st["path_length_m"] == pytest.approx(offline.path_length_m, rel=0.15)


@pytest.mark.parametrize("link", ["tcp", "udp", "serial"])
def test_every_link_kind_drives_the_rover(tmp_path: Path, link: str) -> None:
    fast = speedup_for(FAST)   # what the machine gives now (tests/timing.py)
    port = free_udp_port()
    extra = ["--out", f"udp:127.0.0.1:{port}"] if link == "udp" else []
    with run_sitl(tmp_path, *extra, world="single-block", speedup=fast, pty=link == "serial") as sitl:
        connect = (f"tcp:{sitl.tcp}" if link == "tcp" else f"udp:127.0.0.1:{port}" if link == "udp"
                   else f"{sitl.pty}:921600")
        svc = start_service(tmp_path, connect, "--goal", goal_arg("single-block"), "--arm", speedup=fast)
        try:
            assert svc.wait(90) == 0, svc.log()[-2000:]
        finally:
            svc.stop()
        log = svc.log()
        assert "obstacle met" in log and "goal reached" in log and "mode HOLD" in log


def test_mission_uploaded_by_another_client_is_followed(tmp_path: Path) -> None:
    speedup = speedup_for(SPEEDUP)   # what the machine gives now (tests/timing.py)
    traj = tmp_path / "traj.csv"
    with run_sitl(tmp_path, "--trajectory", str(traj), world="empty", speedup=speedup) as sitl:
        gcs = Client("tcp:" + sitl.tcp)
        gcs.wait_for("EKF_STATUS_REPORT", 30, lambda m: m.flags & 16)
        home = gcs.wait_for("HOME_POSITION", 5) if "HOME_POSITION" not in gcs.latest else gcs.latest["HOME_POSITION"]
        from rover_iba.mavlink.geodesy import latlon_from_ned
        points = [(6.0, 3.0), (10.0, -2.0)]
        items = [(home.latitude, home.longitude)] + [
            tuple(round(v * 1e7) for v in latlon_from_ned(home.latitude * 1e-7, home.longitude * 1e-7, n, e))
            for n, e in points]
        gcs.conn.mav.mission_count_send(1, 1, len(items), 0)
        for _ in items:
            req = gcs.wait_for("MISSION_REQUEST_INT", 5)
            lat, lon = items[req.seq]
            gcs.conn.mav.mission_item_int_send(1, 1, req.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                               M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, int(lat), int(lon), 0, 0)
        assert gcs.wait_for("MISSION_ACK", 5).type == M.MAV_MISSION_ACCEPTED
        gcs.close()
        svc = start_service(tmp_path, f"tcp:{sitl.tcp}", "--mission", "--arm", speedup=speedup)
        try:
            assert svc.wait(90) == 0, svc.log()[-2000:]
        finally:
            svc.stop()
        assert svc.log().count("INFO goal reached (") == 2
    rows = list(csv.DictReader(traj.open()))
    for n, e in points:  # the rover passed within the goal tolerance (+ slack) of each waypoint
        assert min((float(r["x_m"]) - n) ** 2 + (float(r["y_m"]) - e) ** 2 for r in rows) < 0.45 ** 2


def test_pilot_switching_to_manual_stops_the_service_at_once(tmp_path: Path) -> None:
    speedup = speedup_for(SPEEDUP)   # what the machine gives now (tests/timing.py)
    tlog = tmp_path / "run.tlog"
    with run_sitl(tmp_path, "--tlog", str(tlog), world="long-wall", speedup=speedup) as sitl:
        svc = start_service(tmp_path, f"tcp:{sitl.tcp}", "--goal", goal_arg("long-wall"), "--arm",
                            speedup=speedup)
        pilot = Client("tcp:" + sitl.tcp)
        try:
            pilot.wait_for("HEARTBEAT", 30, lambda m: m.custom_mode == 15 and m.base_mode & 128)
            pilot.pump(1.0)  # let it drive for a few simulated seconds
            assert pilot.command(M.MAV_CMD_DO_SET_MODE, 1, 0) == M.MAV_RESULT_ACCEPTED
            assert svc.wait(10) == 5, svc.log()[-2000:]
            # the autopilot's own HEARTBEAT (1/1): the service's own, forwarded, says 0 too
            pilot.pump(1.0)
            assert pilot.wait_for("HEARTBEAT", 5, lambda m: m.get_srcComponent() == 1).custom_mode == 0
        finally:
            svc.stop()
            pilot.close()
    assert "pilot took control" in svc.log()
    # from the SITL's log of every frame: when MANUAL was set, and what the companion sent after
    log = frames_from(tlog, 1)
    manual_at = next(m._timestamp for m in log if m.get_type() == "HEARTBEAT" and m.custom_mode == 0
                     and any(p.get_type() == "HEARTBEAT" and p.custom_mode == 15 and p._timestamp < m._timestamp
                             for p in log))
    companion = frames_from(tlog, 191)
    # counted, not timed: a window in simulated time is a few ms of wall time at this speed-up,
    # and a setpoint the service sent before the HEARTBEAT reached it can be logged after it
    late_setpoints = [m for m in companion if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                      and m._timestamp > manual_at]
    mode_commands = [m for m in companion if m.get_type() == "COMMAND_LONG" and m.command == 176
                     and m._timestamp > manual_at]
    assert len(late_setpoints) <= SETPOINTS_IN_FLIGHT and not mode_commands, \
        [round(m._timestamp - manual_at, 3) for m in late_setpoints]


def _last_t_s(traj: Path) -> float:
    """The SITL's clock at the last row of its trajectory file (flushed every 0.5 simulated s)."""
    rows = traj.read_text().splitlines()[1:] if traj.exists() else []
    return float(rows[-1].split(",", 1)[0]) if rows else 0.0


def _gave_up_on_its_own_clock(log: str) -> None:
    """The service's exit line gives the link's age on its own clock (wall time x the
    speed-up): link_timeout_s (1 s) and then exit_after_s (3 s), judged at 10 Hz ticks
    (gates/link.py). The process's exit and the test's wait are not in it; a tick held up by a
    starved machine is (x2 here: a wall second late adds 2 s), so the bound above is loose."""
    found = re.search(r"no message from the autopilot for ([0-9.]+) s", log)
    assert found is not None, log[-2000:]
    assert 4.0 <= float(found.group(1)) <= 8.0, found.group(0)


def test_killing_the_sitl_ends_in_link_lost(tmp_path: Path) -> None:
    port = free_udp_port()
    with run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{port}", world="long-wall", speedup=2.0) as sitl:
        svc = start_service(tmp_path, f"udp:127.0.0.1:{port}", "--goal", goal_arg("long-wall"), "--arm",
                            speedup=2.0)
        try:
            deadline = time.monotonic() + 30
            while "driving to" not in svc.log() and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(1.0)
            sitl.stop(signal.SIGKILL)
            assert svc.wait(10) == 4, svc.log()[-2000:]
            _gave_up_on_its_own_clock(svc.log())
        finally:
            svc.stop()
        assert "link to the autopilot lost" in svc.log()


def test_bad_usage_and_config_exit_2(tmp_path: Path) -> None:
    (tmp_path / "sensors").mkdir()
    (tmp_path / "sensors" / "lidar72.toml").write_text(LIDAR72.read_text())
    bad = tmp_path / "rover.toml"
    bad.write_text(ROVER_TOML.read_text().replace("stale_s = 0.5", "stale_s = -1"))
    planner = tmp_path / "planner.toml"
    planner.write_text(ROVER_TOML.read_text().replace('name = "iba"', 'name = "ibaa"'))
    cases = [(["--goal", "1,2", "--config", str(bad)], "safety.stale_s"),
             (["--goal", "1,2", "--config", str(planner)], "planner.name"),
             (["--goal", "1,2", "--connect", "bogus"], "connect"),
             (["--goal", "1,2", "--rate", "80"], "rate")]
    for args, key in cases:
        svc = start_service(tmp_path, "udp:14551", *args)
        try:
            assert svc.wait(20) == 2
        finally:
            svc.stop()
        assert "rover-iba: " in svc.log() and key in svc.log(), svc.log()


def test_the_demo_runs_the_sitl_and_the_service_and_draws_the_run(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    from tests.sitl_process import ROOT
    proc = subprocess.Popen([sys.executable, "-m", "sitl.rigs.demo", "--world", str(WORLDS / "single-block.toml"),
                             "--speedup", "10", "--out", str(tmp_path / "demo")], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        stdout, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the demo and the SITL and service it started
            proc.wait(5)
    assert proc.returncode == 0, stdout[-3000:]
    assert "outcome:      goal reached (exit 0)" in stdout and "collisions:   0" in stdout
    assert (tmp_path / "demo" / "live_run.png").stat().st_size > 10_000


def test_sigint_stops_the_rover_and_holds(tmp_path: Path) -> None:
    speedup = speedup_for(SPEEDUP)   # what the machine gives now (tests/timing.py)
    with run_sitl(tmp_path, world="long-wall", speedup=speedup) as sitl:
        svc = start_service(tmp_path, f"tcp:{sitl.tcp}", "--goal", goal_arg("long-wall"), "--arm", speedup=speedup)
        gcs = Client("tcp:" + sitl.tcp)
        try:
            gcs.wait_for("HEARTBEAT", 30, lambda m: m.custom_mode == 15 and m.base_mode & 128)
            gcs.pump(1.0)
            svc.proc.send_signal(signal.SIGINT)
            assert svc.wait(10) == 130, svc.log()[-2000:]
            gcs.wait_for("HEARTBEAT", 5, lambda m: m.custom_mode == 4)  # HOLD
            gcs.conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 100_000, 0, 0, 0, 0, 0)
            gcs.pump(0.5)
            assert abs(gcs.wait_for("LOCAL_POSITION_NED", 5).vx) < 0.05
        finally:
            svc.stop()
            gcs.close()


def test_serve_holds_the_link_without_moving(tmp_path: Path) -> None:
    speedup = speedup_for(SPEEDUP)   # what the machine gives now (tests/timing.py)
    tlog = tmp_path / "run.tlog"
    with run_sitl(tmp_path, "--tlog", str(tlog), world="empty", speedup=speedup) as sitl:
        svc = start_service(tmp_path, f"tcp:{sitl.tcp}", "--serve", speedup=speedup)
        gcs = Client("tcp:" + sitl.tcp)
        # a ground station that has spoken: the SITL routes like ArduPilot, broadcasts only to links
        # where a route was learned (MAVLink_routing.cpp), so a silent one would get none of them
        gcs.heartbeat()
        try:
            deadline = time.monotonic() + 30
            while "serving: waiting for goals" not in svc.log() and time.monotonic() < deadline:
                time.sleep(0.1)
            assert "serving: waiting for goals" in svc.log()
            # the ground station sees the companion's STATUSTEXT
            gcs.wait_for("STATUSTEXT", 5, lambda m: m.text.startswith("rover-iba: serving"))
            svc.proc.send_signal(signal.SIGTERM)
            assert svc.wait(10) == 130
        finally:
            svc.stop()
            gcs.close()
    sent = {m.get_type() for m in frames_from(tlog, 191)}
    commands = {m.command for m in frames_from(tlog, 191) if m.get_type() == "COMMAND_LONG"}
    assert "HEARTBEAT" in sent and "SET_POSITION_TARGET_LOCAL_NED" not in sent
    assert not commands & {176, 400}  # never a mode change or an arm


def test_a_cut_link_ends_in_exit_4_and_the_autopilots_3_s_timeout_stops_the_rover(tmp_path: Path) -> None:
    """The SITL keeps running while the radio link is cut: the service gives up (exit 4) and
    the autopilot drops the last target after its fixed 3 s (Rover/mode_guided.cpp) and the
    rover brakes to rest, as the SITL's ground truth shows."""
    from tests.sitl_process import UdpRelay
    service_port = free_udp_port()
    relay = UdpRelay(service_port)
    traj, tlog = tmp_path / "traj.csv", tmp_path / "run.tlog"
    try:
        with run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{relay.sitl_side}", "--trajectory", str(traj),
                      "--tlog", str(tlog), world="long-wall", speedup=2.0) as sitl:
            svc = start_service(tmp_path, f"udp:127.0.0.1:{service_port}", "--goal", goal_arg("long-wall"),
                                "--arm", speedup=2.0)
            try:
                deadline = time.monotonic() + 30
                while "driving to" not in svc.log() and time.monotonic() < deadline:
                    time.sleep(0.1)
                time.sleep(2.0)  # 4 simulated seconds of driving
                relay.cut()
                cut_s = _last_t_s(traj)
                assert svc.wait(10) == 4, svc.log()[-2000:]
                _gave_up_on_its_own_clock(svc.log())
                # the 3 s timeout, the braking and a rest, all inside the run, on the SITL's clock
                deadline = time.monotonic() + 60.0
                while _last_t_s(traj) < cut_s + 3.0 + 0.44 + 3.0 and time.monotonic() < deadline:
                    time.sleep(0.1)
            finally:
                svc.stop()
            sitl.stop()
    finally:
        relay.close()
    rows = [(float(r["t_s"]), float(r["speed_mps"])) for r in csv.DictReader(traj.open())]
    moving = [t for t, v in rows if abs(v) > 0.01]
    assert moving, "the rover never drove"
    # simulated time of the last setpoint that got through, and of the autopilot's timeout text
    setpoints = sim_stamped(tlog, 191, "SET_POSITION_TARGET_LOCAL_NED")
    texts = [t for t, m in sim_stamped(tlog, 1, "STATUSTEXT") if m.text == "target not received last 3secs, stopping"]
    assert setpoints and len(texts) == 1
    last_setpoint_s = setpoints[-1][0]
    assert 3.0 < texts[0] - last_setpoint_s <= 3.2  # the fixed 3 s after the last setpoint
    stopped_at = max(moving)
    assert stopped_at - last_setpoint_s <= 3.0 + 0.44 / 1.0 + 0.2  # timeout, then braking at 1 m/s^2
    assert rows[-1][0] - stopped_at > 1.0 and all(abs(v) <= 0.01 for t, v in rows if t > stopped_at)
