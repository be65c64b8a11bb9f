"""Faults injected between and around real processes (issue 6): a lossy, jittery link through
``rover-iba-faults``, a blackout, and the service killed or frozen mid-run. Each measured figure
is also appended to out/reliability/figures.jsonl for docs/reliability.md."""

from __future__ import annotations

import csv
import itertools
import json
import os
import signal
import time
import warnings
from contextlib import ExitStack, closing
from pathlib import Path
from typing import Any

import pytest

from rover_iba.world import load_world
from tests.conftest import WORLDS
from tests.figures import record_figure
from tests.sitl_process import Client, free_udp_port, run_sitl, sim_stamped, start_fault_proxy, start_service
from tests.timing import speedup_for, wall_limit_s

pytestmark = pytest.mark.slow
# the service calls the link lost after 1 s of silence ([safety] link_timeout_s); the proxy's own
# measure of the silence it delivered may be a tick or two shorter
LINK_SILENT_MS = 800


def goal_of(world: str) -> str:
    g = load_world(WORLDS / f"{world}.toml").goal
    return f"{g.x_m},{g.y_m}"


def trajectory(path: Path) -> list[dict[str, float]]:
    return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(path.open())]


def test_20_percent_loss_both_ways_and_50_ms_jitter_still_reaches_without_collision(tmp_path: Path) -> None:
    _lossy_batch(tmp_path, ["clutter-dense"])   # the densest public world: the most decisions on a lossy link


def _lossy_batch(tmp_path: Path, worlds: list[str]) -> None:
    speedup = speedup_for(5.0, runs=len(worlds))   # 5 idle, scaled by the CPU share and the rovers (tests/timing.py)
    runs: list[Any] = []
    with ExitStack() as stack:
        for world in worlds:
            service_port = free_udp_port()
            proxy = start_fault_proxy(tmp_path, service_port, "--both", "loss=20,jitter_ms=50", "--seed",
                                      str(len(runs) + 1), speedup=speedup)
            stack.callback(proxy.stop)
            traj = tmp_path / f"{world}.csv"
            stack.enter_context(run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{proxy.listen_port}", "--no-tcp",
                                         "--trajectory", str(traj), "--lidar-hz", "20", world=world,
                                         speedup=speedup))
            stats = tmp_path / f"{world}.json"
            svc = start_service(tmp_path, f"udp:127.0.0.1:{service_port}", "--goal", goal_of(world), "--arm",
                                "--stats", str(stats), speedup=speedup)
            stack.callback(svc.stop)
            runs.append((world, proxy, svc, traj, stats))
        limit_s = wall_limit_s(600.0, speedup)   # sim-s; clutter-dense offline: 61.8 m, 140 s at 0.44 m/s
        codes = {world: svc.wait(limit_s) for world, _, svc, _, _ in runs}
        link_stats = {world: proxy.stop() for world, proxy, _, _, _ in runs}
    for world, _, svc, traj, stats in runs:
        log = svc.log()
        assert codes[world] == 0, (world, log[-2000:])
        gap_ms = link_stats[world]["to_service"].get("max_gap_ms", 0)
        if "link to the autopilot lost" in log:
            # Only a false loss fails: the link really was silent past the service's 1 s timeout
            # when the proxy itself delivered nothing that long (a starved SITL or proxy on a
            # loaded machine: 20 % loss alone cannot make such a gap at 20 Hz). A loss declared
            # while datagrams kept coming is the service's fault.
            assert gap_ms >= LINK_SILENT_MS, (world, f"false link loss: the longest silence delivered was {gap_ms} ms")
            warnings.warn(f"{world}: link loss after a real {gap_ms} ms silence from the starved upstream",
                          stacklevel=1)
        rows = trajectory(traj)
        assert all(r["collided"] == 0 for r in rows), world
        for direction, c in link_stats[world].items():
            assert 0.15 < c["lost"] / c["in"] < 0.25, (world, direction, c)
        st = json.loads(stats.read_text())
        down = link_stats[world]["to_service"]
        record_figure("reliability", "lossy link", world=world, loss_pct=20, jitter_ms=50, outcome="reached",
                      time_s=round(st["time_s"], 1), path_m=round(st["path_length_m"], 1),
                      stale_ticks=st["stale_ticks"], collisions=0, lost_to_service=down["lost"],
                      in_to_service=down["in"], max_gap_ms=gap_ms)


def _setpoints(tlog: Path) -> list[tuple[float, float]]:
    """(simulated time, forward speed) of every setpoint the SITL received from the service."""
    return [(t, float(m.vx)) for t, m in sim_stamped(tlog, 191, "SET_POSITION_TARGET_LOCAL_NED")]


def test_a_blackout_toward_the_service_stops_it_and_it_resumes_on_fresh_data(tmp_path: Path) -> None:
    """Nothing reaches the service for 3 s (its own commands still reach the autopilot): it must
    go to zero velocity, declare the link lost, and drive on only once pose and ranges are fresh."""
    speedup = speedup_for(5.0)   # 5 on an idle machine, scaled by the CPU share there is (tests/timing.py)
    service_port = free_udp_port()
    tlog, traj = tmp_path / "run.tlog", tmp_path / "traj.csv"
    proxy = start_fault_proxy(tmp_path, service_port, "--to-service", "blackout=20-23", speedup=speedup)
    try:
        with run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{proxy.listen_port}", "--no-tcp", "--tlog", str(tlog),
                      "--trajectory", str(traj), world="long-wall", speedup=speedup):
            svc = start_service(tmp_path, f"udp:127.0.0.1:{service_port}", "--goal", goal_of("long-wall"), "--arm",
                                speedup=speedup)
            try:
                svc.wait_log("link to the autopilot back", 60)
                time.sleep(1.0)   # 5 simulated seconds of driving on
                svc.proc.send_signal(signal.SIGTERM)
                assert svc.wait(10) == 130, svc.log()[-2000:]
            finally:
                svc.stop()
    finally:
        counts = proxy.stop()
    assert counts["to_service"]["blackout"] > 50
    log = svc.log()
    assert log.index("link to the autopilot lost") < log.index("link to the autopilot back")
    points = _setpoints(tlog)
    # the longest run of zero-speed setpoints: the blackout, less what it takes to notice
    best: tuple[float, float] = (0.0, 0.0)
    start: float | None = None
    for t, vx in points:
        if abs(vx) < 1e-6:
            start = t if start is None else start
            if t - start > best[1] - best[0]:
                best = (start, t)
        else:
            start = None
    zero_s = best[1] - best[0]
    # the blackout on the SITL's clock: the stamps of the first and last frames it dropped (the
    # proxy schedules it on its own clock, wall time x the asked speed-up, which a SITL starved
    # of CPU does not keep). Noticed within stale_s (0.5 s) and a tick; resumed on fresh data.
    dropped = counts["to_service"]
    blackout_s = (dropped["blackout_last_ms"] - dropped["blackout_first_ms"]) / 1000.0
    # 3 s asked; a SITL at under a third of the speed-up asked makes it too short to judge
    assert blackout_s > 1.0, dropped
    assert blackout_s - 0.8 <= zero_s <= blackout_s + 0.6, (best, blackout_s)
    moving_after = [t for t, vx in points if t > best[1] and abs(vx) > 1e-6]
    assert moving_after, "never drove on after the blackout"
    assert all(r["collided"] == 0 for r in trajectory(traj))
    record_figure("reliability", "blackout to the service", blackout_s=round(blackout_s, 2),
                  zero_setpoints_s=round(zero_s, 2), resumed_after_s=round(moving_after[0] - best[1], 2))


GUIDED_TIMEOUT_S = 3.0        # Rover/mode_guided.cpp: fixed, no parameter (Rover has no GUID_TIMEOUT)
BRAKING_S = 0.44 / 1.0        # from the vehicle's 0.44 m/s at its 1 m/s^2 deceleration (configs/rover.toml)


def _sim_now(watch: Client, wall_limit_s: float = 10.0) -> int:
    """The SITL's clock now: what waited in the socket is taken in first (when the buffer
    overflowed it kept the oldest datagrams), then the next stamped message counts."""
    watch.drain()
    for msg in watch.until(time.monotonic() + wall_limit_s):
        stamp = int(getattr(msg, "time_boot_ms", 0) or 0)
        if stamp:
            return stamp
    raise AssertionError(f"no stamped message from the SITL in {wall_limit_s} s")


def _sim_wait(watch: Client, sim_s: float, wall_limit_s: float = 60.0) -> None:
    """Until the SITL's clock (time_boot_ms of what it streams) has moved on ``sim_s``."""
    start, deadline = _sim_now(watch), time.monotonic() + wall_limit_s
    for msg in watch.until(deadline):
        if int(getattr(msg, "time_boot_ms", 0) or 0) >= start + sim_s * 1000:
            return
    raise AssertionError(f"the SITL's clock did not move {sim_s} s in {wall_limit_s} s")


@pytest.mark.parametrize("how", ["SIGKILL", "SIGSTOP"])
def test_a_killed_or_frozen_service_is_stopped_by_the_autopilots_3_s_timeout(tmp_path: Path, how: str) -> None:
    """Nothing but the autopilot stops the rover when the service dies or freezes: 3 s after the
    last setpoint it drops the target ("target not received last 3secs, stopping") and brakes."""
    speedup = speedup_for(5.0)   # 5 on an idle machine, scaled by the CPU share there is (tests/timing.py)
    port, watch_port = free_udp_port(), free_udp_port()
    watch = Client(f"udpin:127.0.0.1:{watch_port}")   # the SITL's clock, from its 1 Hz default streams
    tlog, traj = tmp_path / "run.tlog", tmp_path / "traj.csv"
    with closing(watch), \
            run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{port}", "--out", f"udp:127.0.0.1:{watch_port}", "--no-tcp",
                     "--tlog", str(tlog), "--trajectory", str(traj), world="long-wall", speedup=speedup) as sitl:
        svc = start_service(tmp_path, f"udp:127.0.0.1:{port}", "--goal", goal_of("long-wall"), "--arm",
                            speedup=speedup)
        try:
            svc.wait_log("driving to", 30)
            _sim_wait(watch, 5.0)   # 5 simulated seconds of driving
            os.kill(svc.proc.pid, signal.SIGKILL if how == "SIGKILL" else signal.SIGSTOP)
            # 6 simulated seconds frozen or dead, by the SITL's own clock: past the 3 s timeout and
            # the braking however slowly a loaded machine ran the SITL
            _sim_wait(watch, GUIDED_TIMEOUT_S + BRAKING_S + 2.5)
            if how == "SIGSTOP":
                os.kill(svc.proc.pid, signal.SIGCONT)   # it carries on: lost, then fresh data, then driving
                svc.wait_log("fresh data after the stall", 30)
                assert "service stalled for" in svc.log() and "fresh data after the stall" in svc.log(), \
                    svc.log()[-2000:]
                time.sleep(1.0)
                svc.proc.send_signal(signal.SIGTERM)
                assert svc.wait(10) == 130, svc.log()[-2000:]
        finally:
            if svc.proc.poll() is None and how == "SIGSTOP":
                os.kill(svc.proc.pid, signal.SIGCONT)
            svc.stop()
        sitl.stop()
    points = _setpoints(tlog)
    gaps = [(a[0], b[0]) for a, b in itertools.pairwise(points) if b[0] - a[0] > 2.0]
    last_before = gaps[0][0] if gaps else points[-1][0]
    texts = [t for t, m in sim_stamped(tlog, 1, "STATUSTEXT") if m.text == "target not received last 3secs, stopping"]
    assert texts, "the autopilot never dropped the target"
    assert GUIDED_TIMEOUT_S < texts[0] - last_before <= GUIDED_TIMEOUT_S + 0.1   # simulated seconds (tlog stamps)
    rows = trajectory(traj)
    moving_before = [r["t_s"] for r in rows if r["t_s"] <= last_before and abs(r["speed_mps"]) > 0.05]
    assert moving_before, "the rover was not driving when the service went away"
    stopped_at = next(r["t_s"] for r in rows if r["t_s"] > last_before + GUIDED_TIMEOUT_S
                      and abs(r["speed_mps"]) <= 0.01)
    assert stopped_at - last_before <= GUIDED_TIMEOUT_S + BRAKING_S + 0.1   # the timeout, then braking
    assert all(r["collided"] == 0 for r in rows)
    if how == "SIGSTOP":
        assert [t for t, vx in points if t > last_before + 2.0 and abs(vx) > 1e-6], "never drove on after SIGCONT"
    record_figure("reliability", f"service {how}", timeout_s=GUIDED_TIMEOUT_S,
                  stop_text_after_last_setpoint_s=round(texts[0] - last_before, 2),
                  stopped_after_last_setpoint_s=round(stopped_at - last_before, 2))
