"""SITL and service performance: CPU, clock drift, and the service's latency, CPU and memory.

    python -m sitl.rigs.benchmark --out out/bench-sitl [--seconds 30]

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
import math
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

ROOT = Path(__file__).resolve().parents[2]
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


def _start(s: Scenario, stats: Path, world: str = "empty") -> tuple[subprocess.Popen[str], str]:
    cmd = [sys.executable, "-m", "sitl.cli", "--world", str(ROOT / f"configs/worlds/{world}.toml"),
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


@dataclass
class ServiceResult:
    sensors: str
    control_rate_hz: float
    wall_s: float
    cpu_frac_of_core: float
    rss_mb_max: float
    latency_ms_p50: float
    latency_ms_p99: float
    latency_samples: int
    ticks_per_s: float


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


def run_service(sensors: str, rate_hz: float, seconds: float) -> ServiceResult:
    """The SITL (paper world, real time) and rover-iba at ``rate_hz``, measured from outside."""
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "service.json"
        s = Scenario("service", 1.0, sensors, seconds)
        sitl, address = _start(s, Path(tmp) / "sitl.json", world="paper")
        world_goal = "52.4,0"
        svc = subprocess.Popen([sys.executable, "-m", "rover_iba.cli", "--connect", address, "--goal", world_goal,
                                "--arm", "--rate", str(rate_hz),
                                "--config", str(ROOT / "configs/rover.toml"), "--stats", str(stats)],
                               cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(12.0)  # boot (6 s), GUIDED, arm: then measure while it drives
            cpu0, t0 = _proc_cpu_s(svc.pid), time.monotonic()
            rss = 0.0
            while time.monotonic() - t0 < seconds and svc.poll() is None:
                rss = max(rss, _proc_rss_mb(svc.pid))
                time.sleep(0.5)
            cpu1, t1 = _proc_cpu_s(svc.pid), time.monotonic()
        finally:
            for proc in (svc, sitl):
                if proc.poll() is None:
                    os.kill(proc.pid, signal.SIGTERM)
                proc.wait(20)
        st = json.loads(stats.read_text())
    return ServiceResult(Path(sensors).stem, rate_hz, t1 - t0, (cpu1 - cpu0) / (t1 - t0), rss,
                         st["latency_ms_p50"], st["latency_ms_p99"], st["latency_samples"],
                         st["ticks"] / max(st["drive_s"], 1e-9))


def service_markdown(results: list[ServiceResult]) -> str:
    lines = ["## Companion service", "",
             "The same script starts the SITL on the paper world in real time and `rover-iba --connect tcp:...`"
             " against it, and measures the service process from outside while it drives (after start-up):"
             " CPU time over wall time from /proc, the largest resident set seen, and the service's own record of"
             " the time from the arrival of the range message that released a control tick to the setpoint"
             " it caused. Targets (issue 4): p99 ≤ 5 ms; at 20 Hz ≤ 10 % of one core and ≤ 80 MB.", "",
             "| sensors | control rate | measured s | CPU (% of a core) | max RSS (MB) | latency p50 (ms) |"
             " latency p99 (ms) | samples | ticks per driving s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.sensors} | {r.control_rate_hz:g} Hz | {r.wall_s:.0f} | {100 * r.cpu_frac_of_core:.1f} |"
                     f" {r.rss_mb_max:.0f} | {r.latency_ms_p50:.2f} | {r.latency_ms_p99:.2f} | {r.latency_samples} |"
                     f" {r.ticks_per_s:.1f} |")
    lines += ["", "On a Raspberry Pi 4 (Cortex-A72 at 1.5–1.8 GHz) expect several times the CPU time per tick of"
              " this x86 machine, an estimate we have not measured: the per-tick work is the planner step and"
              " pymavlink's pure-Python parsing, both single-threaded, so CPU share scales with the rate and"
              " the latency with single-core speed, while memory does not change."]
    return "\n".join(lines) + "\n"


def markdown(results: list[Result], seconds: float) -> str:
    lines = ["## Bundled SITL", "",
             f"`python -m sitl.rigs.benchmark` (`make bench-sitl`) on this machine ({platform.machine()},"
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
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.benchmark", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("out/bench-sitl"))
    p.add_argument("--seconds", type=float, default=30.0, help="wall seconds per scenario")
    p.add_argument("--no-service", action="store_true", help="only the SITL scenarios")
    args = p.parse_args(argv)
    scenarios = [Scenario("real time", 1.0, "configs/sensors/lidar72.toml", args.seconds),
                 Scenario("real time", 1.0, "configs/sensors/ardupilot8.toml", args.seconds),
                 Scenario("speedup 20", 20.0, "configs/sensors/lidar72.toml", args.seconds),
                 Scenario("speedup 20", 20.0, "configs/sensors/ardupilot8.toml", args.seconds),
                 Scenario("speedup 50", 50.0, "configs/sensors/lidar72.toml", args.seconds)]
    services = [] if args.no_service else [run_service(sensors, rate, args.seconds)
                                           for sensors, rate in (("configs/sensors/lidar72.toml", 20.0),
                                                                 ("configs/sensors/ardupilot8.toml", 20.0),
                                                                 ("configs/sensors/lidar72.toml", 10.0))]
    for sr in services:
        print(f"service {sr.sensors:10s} {sr.control_rate_hz:g} Hz cpu {100 * sr.cpu_frac_of_core:5.1f} % rss "
              f"{sr.rss_mb_max:.0f} MB latency p99 {sr.latency_ms_p99:.2f} ms", flush=True)
    results = []
    for s in scenarios:
        r = run(s)
        print(f"{r.name:12s} {r.sensors:10s} cpu {100 * r.cpu_frac_of_core:5.1f} %  drift sitl "
              f"{100 * r.drift_frac_sitl:+.2f} %  client {100 * r.drift_frac_client:+.2f} %", flush=True)
        results.append(r)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"sitl": [asdict(r) for r in results],
                                                       "service": [asdict(r) for r in services]}, indent=1) + "\n")
    (args.out / "sitl.md").write_text(markdown(results, args.seconds) + ("\n" + service_markdown(services)
                                                                          if services else ""))
    print(f"wrote {args.out / 'sitl.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
