"""SITL performance: CPU at real time with a 20 Hz sensor stream, and clock drift at speedup.

    python -m sitl.benchmark --out out/bench-sitl [--seconds 30]

Each scenario starts ``rover-iba-sitl`` as its own process on a free port with a pymavlink
client that asks for LOCAL_POSITION_NED, ATTITUDE and DISTANCE_SENSOR at 20 Hz (the lidar
bridge's OBSTACLE_DISTANCE also at 20 Hz), arms, and keeps the rover circling in GUIDED with
speed + turn-rate setpoints. Figures: the SITL's own CPU time over wall time (from its
``--stats``), the simulated clock against the wall clock as the SITL measures it, and the same as
the client sees it (time_boot_ms advance over wall time). Results go to ``results.json`` and a
markdown section ``sitl.md`` that ``make bench-docs`` puts into docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pymavlink import mavutil

ROOT = Path(__file__).resolve().parent.parent
M: Any = mavutil.mavlink


@dataclass
class Scenario:
    name: str
    speedup: float
    sensors: str
    wall_s: float


@dataclass
class Result:
    name: str
    speedup_asked: float
    sensors: str
    wall_s: float
    sim_s: float
    cpu_frac_of_core: float
    drift_frac_sitl: float
    drift_frac_client: float
    messages_received: int
    sensor_messages_per_sim_s: float
    collisions: int


def _start(s: Scenario, stats: Path) -> tuple[subprocess.Popen[str], str]:
    cmd = [sys.executable, "-m", "sitl.cli", "--world", str(ROOT / "configs/worlds/empty.toml"),
           "--vehicle", str(ROOT / "configs/rover.toml"), "--sensors", str(ROOT / s.sensors),
           "--tcp", "0", "--speedup", str(s.speedup), "--lidar-hz", "20", "--stats", str(stats)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    address = ""
    for line in proc.stdout:
        if line.startswith("rover-iba-sitl: tcp:"):
            address = line.strip().removeprefix("rover-iba-sitl: ")
        if line.startswith("rover-iba-sitl: world"):
            break
    if not address:
        proc.kill()
        raise RuntimeError("the SITL did not start")
    return proc, address


def run(s: Scenario) -> Result:
    with tempfile.TemporaryDirectory() as tmp:
        stats_path = Path(tmp) / "stats.json"
        proc, address = _start(s, stats_path)
        try:
            conn: Any = mavutil.mavlink_connection(address, source_system=255, source_component=190)
            conn.wait_heartbeat(timeout=20)
            for msg_id in (32, 30, 132):
                conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 50_000, 0, 0, 0, 0, 0)
            armed = False
            first: tuple[float, int] | None = None
            last: tuple[float, int] = (0.0, 0)
            count = sensors = 0
            next_cmd = 0.0
            end = time.monotonic() + s.wall_s
            while time.monotonic() < end:
                now = time.monotonic()
                if now >= next_cmd:
                    next_cmd = now + 0.05
                    if not armed:
                        conn.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0)
                        conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                    conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_NED, 1479, 0, 0, 0,
                                                                0.4, 0, 0, 0, 0, 0, 0, 0.2)
                msg = conn.recv_msg()
                if msg is None:
                    time.sleep(0.001)
                    continue
                count += 1
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
                    armed = True
                if kind in ("DISTANCE_SENSOR", "OBSTACLE_DISTANCE") and first is not None:
                    sensors += 1  # counted over the same span as the clock figure
                if kind == "LOCAL_POSITION_NED":
                    stamp = (time.monotonic(), int(msg.time_boot_ms))
                    if first is None:
                        first = stamp
                    last = stamp
            conn.close()
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGTERM)
            proc.wait(20)
        st = json.loads(stats_path.read_text())
    client_drift = 0.0
    sim_seen = 0.0
    if first is not None and last[0] > first[0]:
        sim_seen = (last[1] - first[1]) / 1000.0
        client_drift = 1.0 - sim_seen / ((last[0] - first[0]) * s.speedup)
    return Result(s.name, s.speedup, Path(s.sensors).stem, st["wall_s"], st["sim_s"], st["cpu_frac_of_core"],
                  st["drift_frac"], client_drift, count, sensors / max(sim_seen, 1e-9), st["collisions"])


def markdown(results: list[Result], seconds: float) -> str:
    lines = ["## Bundled SITL", "",
             f"`python -m sitl.benchmark` (`make bench-sitl`) on this machine ({platform.machine()},"
             f" {os.cpu_count()} cores, Python {platform.python_version()}); each scenario {seconds:g} s of wall"
             " time with one pymavlink client asking for LOCAL_POSITION_NED, ATTITUDE and DISTANCE_SENSOR at"
             " 20 Hz (lidar layouts also stream OBSTACLE_DISTANCE at 20 Hz) while the rover circles in GUIDED."
             " CPU is the SITL process's own CPU time over wall time; drift is 1 − (simulated time advanced) /"
             " (wall time × speedup), as the SITL measures it and as the client sees it from time_boot_ms.",
             "Targets (issue 3): ≤ 15 % of one core at speedup 1 with a 20 Hz sensor stream; |drift| < 1 % at"
             " speedup 20.", "",
             "| scenario | sensors | speedup | simulated s | CPU (% of a core) | drift, SITL | drift, client |"
             " sensor msgs per sim s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.name} | {r.sensors} | {r.speedup_asked:g} | {r.sim_s:.1f} | {100 * r.cpu_frac_of_core:.1f}"
                     f" | {100 * r.drift_frac_sitl:+.2f} % | {100 * r.drift_frac_client:+.2f} % |"
                     f" {r.sensor_messages_per_sim_s:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.benchmark", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("out/bench-sitl"))
    p.add_argument("--seconds", type=float, default=30.0, help="wall seconds per scenario")
    args = p.parse_args(argv)
    scenarios = [Scenario("real time", 1.0, "configs/sensors/lidar72.toml", args.seconds),
                 Scenario("real time", 1.0, "configs/sensors/ardupilot8.toml", args.seconds),
                 Scenario("speedup 20", 20.0, "configs/sensors/lidar72.toml", args.seconds),
                 Scenario("speedup 20", 20.0, "configs/sensors/ardupilot8.toml", args.seconds),
                 Scenario("speedup 50", 50.0, "configs/sensors/lidar72.toml", args.seconds)]
    results = []
    for s in scenarios:
        r = run(s)
        print(f"{r.name:12s} {r.sensors:10s} cpu {100 * r.cpu_frac_of_core:5.1f} %  drift sitl "
              f"{100 * r.drift_frac_sitl:+.2f} %  client {100 * r.drift_frac_client:+.2f} %", flush=True)
        results.append(r)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps([asdict(r) for r in results], indent=1) + "\n")
    (args.out / "sitl.md").write_text(markdown(results, args.seconds))
    print(f"wrote {args.out / 'sitl.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
