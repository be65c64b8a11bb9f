"""A service frozen at the worst moment: the autopilot runs the last setpoint for its fixed 3 s
(ArduPilot Rover's GUIDED timeout, which the bundled SITL keeps) and then brakes, so every
setpoint must be safe to run that long (rover_iba/setpoint_safety.py). SIGSTOP while approaching
a wall head-on at the meet distance, and mid-turn beside a wall; the SITL's ground truth must show
no contact, and the service must drive on after SIGCONT."""

from __future__ import annotations

import csv
import os
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from rover_iba.world import load_world
from tests.conftest import WORLDS
from tests.sitl_process import Client, free_udp_port, run_sitl, start_service
from tests.timing import speedup_for

pytestmark = pytest.mark.slow
M = mavutil.mavlink
RADIUS = 0.3


def _freeze_when(tmp_path: Path, world: str, trigger: Callable[[Any, Any, float], bool], after: str = "",
                 sensors: str = "lidar72") -> tuple[list[dict[str, str]], float, str]:
    """Drive ``world``; SIGSTOP the service at the first pose ``trigger`` accepts (pose, attitude,
    clearance of the body) once its log says ``after``, hold it 6 simulated seconds, SIGCONT, let
    it drive on for a while.
    Returns the ground truth, the clearance when frozen, and the service log."""
    speedup = speedup_for(5.0)
    w = load_world(WORLDS / f"{world}.toml")
    solids = w.solids
    port = free_udp_port()
    traj = tmp_path / f"{world}.csv"
    root = Path(__file__).resolve().parent.parent
    with run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{port}", "--trajectory", str(traj), "--sensors",
                  str(root / "configs" / "sensors" / f"{sensors}.toml"), world=world, speedup=speedup) as sitl:
        watch = Client("tcp:" + sitl.tcp)
        svc = start_service(tmp_path, f"udp:127.0.0.1:{port}", "--goal", f"{w.goal.x_m},{w.goal.y_m}", "--arm",
                            speedup=speedup)
        frozen_clearance = float("nan")
        try:
            watch.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000)
            watch.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 50_000)
            deadline = time.monotonic() + 240
            while time.monotonic() < deadline:
                watch.wait_for("LOCAL_POSITION_NED", 30)
                watch.drain()                          # judge the newest pose, not a backlog's
                m, att = watch.latest["LOCAL_POSITION_NED"], watch.latest.get("ATTITUDE")
                clearance = solids.clearance(m.x, m.y) - RADIUS
                if att is not None and trigger(m, att, clearance) and after in svc.log():
                    os.kill(svc.proc.pid, signal.SIGSTOP)
                    frozen_clearance = clearance
                    break
            assert frozen_clearance == frozen_clearance, f"never triggered; {svc.log()[-1500:]}"
            # the SITL's clock now, not at a message this reader had yet to catch up on
            watch.drain()
            t0 = watch.latest["LOCAL_POSITION_NED"].time_boot_ms
            watch.wait_for("LOCAL_POSITION_NED", 60, lambda s: s.time_boot_ms > t0 + 6000)   # 6 s of SITL time
            os.kill(svc.proc.pid, signal.SIGCONT)
            assert svc.wait_log("fresh data after the stall: driving on", 60), svc.log()[-2000:]
            watch.drain()
            t1 = watch.latest["LOCAL_POSITION_NED"].time_boot_ms
            watch.wait_for("LOCAL_POSITION_NED", 60, lambda s: s.time_boot_ms > t1 + 8000)    # and on for 8 s
        finally:
            if svc.proc.poll() is None:
                os.kill(svc.proc.pid, signal.SIGCONT)
            svc.stop()
            watch.close()
    rows = list(csv.DictReader(traj.open()))
    return rows, frozen_clearance, svc.log()


def test_frozen_while_approaching_a_wall_head_on_at_the_meet_distance(tmp_path: Path) -> None:
    # single-block: the face at x = 10; the body 1.0-1.4 m from it, nose on
    rows, frozen, log = _freeze_when(tmp_path, "single-block",
                                     lambda m, att, clr: m.x >= 8.3 and abs(m.y) < 0.5 and abs(att.yaw) < 0.3)
    assert 0.9 <= frozen <= 1.5, frozen
    assert not [r for r in rows if r["collided"] != "0"], log[-1500:]
    stopped = [r for r in rows if float(r["x_m"]) > 8.0]
    closest = min(10.0 - RADIUS - float(r["x_m"]) for r in stopped if abs(float(r["y_m"])) < 2.9)
    assert closest > 0.0


def test_frozen_mid_turn_beside_a_wall(tmp_path: Path) -> None:
    # long-wall: following the wall, turning, the body within 0.8 m of it
    rows, frozen, log = _freeze_when(tmp_path, "long-wall",
                                     lambda m, att, clr: clr < 0.8 and abs(att.yawspeed) > 0.2,
                                     after="obstacle met, following")
    assert frozen < 0.8
    assert not [r for r in rows if r["collided"] != "0"], log[-1500:]
