"""A long run with random faults and goals: ``python -m sitl.rigs.soak --minutes 30 --speedup 10``.

The whole product on loopback: a broker, the SITL on an open world with a random schedule of
sensor and pose faults, ``rover-iba-faults`` on the MAVLink link (light loss and jitter all the
time, random blackouts), and ``rover-iba --serve --mqtt`` taking random goals, a new one each
time the last ends. It samples the service's resident memory every 10 s (with
``--trace-memory`` the service also traces its allocations into memory.txt,
rover_iba/memtrace.py) and at the end reports:
crashes (the service or SITL gone), collisions (SITL ground truth), memory growth (last sample
against the one at 10 % of the run), goals sent / reached / otherwise ended, and how the
service answered each kind of fault (its log). Not part of ``make test``; the figures of a run
go into docs/reliability.md.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from rover_iba.memtrace import resident_kb
from rover_iba.mqtt.connection import make_client
from rover_iba.mqtt.protocol import ends_goal
from sitl.ports import free_udp_port
from sitl.rigs.mqtt_broker import ROOT, Broker, run_broker
from sitl.rigs.processes import end_all

WORLD = "clutter"
ANSWERS = {   # fault -> what the service's log must show for it
    "stop": "stale ranges, stopped",
    "gps_jump": "pose jumped",
    "pose_freeze": "position not changing while driving",
    "blackout": "link to the autopilot lost",
}


def fault_schedule(sim_s: float, rng: random.Random) -> tuple[list[str], list[str], dict[str, int]]:
    """Random, non-overlapping fault windows: SITL --sensor-fault specs, proxy blackouts, counts."""
    sensor: list[str] = []
    blackouts: list[str] = []
    counts: dict[str, int] = {}
    t = 60.0
    kinds = ["dropout", "spurious", "false_free", "stop", "gps_jump", "pose_freeze", "noise", "blackout"]
    while t < sim_s - 60:
        kind = rng.choice(kinds)
        length = rng.uniform(2.0, 8.0)
        if kind == "blackout":
            blackouts.append(f"{t:.1f}-{t + min(length, 3.0):.1f}")
        else:
            value = {"dropout": ",value=0.2", "spurious": ",value=0.03", "noise": ",value=0.05",
                     "gps_jump": f",value={rng.uniform(2, 6):.1f}"}.get(kind, "")
            beams = f",beams={rng.randrange(0, 360)}-{rng.randrange(0, 360)}" if kind == "false_free" else ""
            sensor.append(f"{kind}:start={t:.1f},end={t + length:.1f}{value}{beams}")
        counts[kind] = counts.get(kind, 0) + 1
        t += length + rng.uniform(20.0, 60.0)
    return sensor, blackouts, counts


async def _drive(broker: Broker, minutes: float, rng: random.Random, svc: subprocess.Popen[bytes],
                 samples: list[tuple[float, int]]) -> dict[str, int]:
    goals = {"sent": 0, "reached": 0, "ended otherwise": 0, "refused": 0}
    end = time.monotonic() + minutes * 60.0
    next_sample = time.monotonic()
    current: str | None = None
    async with make_client(broker.login("operator"), "soak", max_queued_incoming=10_000) as client:
        await client.subscribe("rover-iba/rover1/#", qos=1)
        messages = client.messages.__aiter__()
        ready = False
        while time.monotonic() < end and svc.poll() is None:
            if time.monotonic() >= next_sample:
                kb = resident_kb(svc.pid)
                if kb is not None:
                    samples.append((time.monotonic(), kb))
                next_sample += 10.0
            if ready and current is None:
                current = f"soak-{goals['sent']}"
                goal = {"id": current, "x_m": round(rng.uniform(2, 40), 1), "y_m": round(rng.uniform(-8, 8), 1)}
                await client.publish("rover-iba/rover1/goal", json.dumps(goal), qos=1)
                goals["sent"] += 1
            try:
                m = await asyncio.wait_for(messages.__anext__(), 1.0)
            except TimeoutError:
                continue
            try:
                doc = json.loads(m.payload if isinstance(m.payload, bytes) else b"")
            except ValueError:
                continue
            topic = m.topic.value
            if topic.endswith("/state") and isinstance(doc, dict):
                ready = bool(doc.get("ready")) and doc.get("mode") in ("HOLD", "GUIDED")
            elif topic.endswith("/ack") and isinstance(doc, dict) and doc.get("id") == current and not doc["accepted"]:
                goals["refused"] += 1
                current = None
            elif topic.endswith("/event") and isinstance(doc, dict) and doc.get("goal_id") == current \
                    and ends_goal(doc):
                goals["reached" if doc["event"] == "reached" else "ended otherwise"] += 1
                current = None
    return goals


def rss_trend(samples: list[tuple[float, int]]) -> dict[str, float]:
    """The resident set's trend, less at the mercy of one sample than last-against-10 % (glibc's
    heap swings by several MB from one sample to the next): the median of the run's last tenth
    against the median of its second tenth, and the least-squares slope after the first tenth
    (MB a minute of wall time). ``samples`` are (monotonic s, kB)."""
    n = len(samples)
    if n < 20:
        return {}
    tenth = n // 10
    early_kb = statistics.median_high(kb for _, kb in samples[tenth:2 * tenth])
    late_kb = statistics.median_high(kb for _, kb in samples[-tenth:])
    t, kb = np.array(samples[tenth:], dtype=np.float64).T
    slope_kb_s = float(np.polyfit(t - t[0], kb, 1)[0])
    return {"median_2nd_tenth": early_kb, "median_last_tenth": late_kb,
            "median_growth_pct": round(100.0 * (late_kb - early_kb) / early_kb, 1),
            "slope_mb_per_min": round(slope_kb_s * 60.0 / 1024.0, 3)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.soak", description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=Path("out/soak"))
    p.add_argument("--trace-memory", action="store_true",
                   help="the service traces its allocations into OUT/memory.txt "
                        "(slower; RSS then includes tracemalloc's own)")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    sim_s = args.minutes * 60.0 * args.speedup
    sensor, blackouts, counts = fault_schedule(sim_s, rng)
    procs: list[subprocess.Popen[bytes]] = []
    samples: list[tuple[float, int]] = []
    result: dict[str, Any] = {"minutes": args.minutes, "speedup": args.speedup, "simulated_s": sim_s,
                              "faults_scheduled": counts}
    # tracemalloc slows Python down and its own tables are not in what it traces: on only when asked,
    # and then the RSS figures are not the service's
    # (one frame a traceback: at 8 the service fell behind at x5, docs/reliability.md)
    trace = ({"ROVER_IBA_TRACEMALLOC": str((args.out / "memory.txt").resolve()),
              "ROVER_IBA_TRACEMALLOC_FRAMES": os.environ.get("ROVER_IBA_TRACEMALLOC_FRAMES", "1")}
             if args.trace_memory else {})
    with run_broker(args.out.resolve(), ("operator", "rover1")) as broker:
        try:
            service_port = free_udp_port()
            spec = "loss=2,jitter_ms=20" + (f",blackout={';'.join(blackouts)}" if blackouts else "")
            proxy = subprocess.Popen([sys.executable, "-m", "sitl.rigs.faultproxy", "--service", str(service_port),
                                      "--both", "loss=2,jitter_ms=20", "--to-service", spec, "--speedup",
                                      str(args.speedup), "--stats", str(args.out / "faults.json")],
                                     cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=False)
            procs.append(proxy)
            assert proxy.stdout is not None
            line = proxy.stdout.readline().decode()
            proxy_port = int(line.split("udp:127.0.0.1:")[1].split()[0])
            sitl_cmd = [sys.executable, "-m", "sitl.cli", "--world", f"configs/worlds/{WORLD}.toml", "--no-tcp",
                        "--out", f"udp:127.0.0.1:{proxy_port}", "--speedup", str(args.speedup), "--lidar-hz", "20",
                        "--param", "INITIAL_MODE=4", "--stats", str(args.out / "sitl-stats.json")]
            for s in sensor:
                sitl_cmd += ["--sensor-fault", s]
            with open(args.out / "sitl.log", "wb") as log:
                procs.append(subprocess.Popen(sitl_cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log))
            with open(args.out / "service.log", "wb") as log:
                svc = subprocess.Popen([sys.executable, "-m", "rover_iba.cli", "--connect",
                                        f"udp:127.0.0.1:{service_port}", "--serve", "--mqtt", broker.url,
                                        "--vehicle-id", "rover1", "--arm", "--speedup", str(args.speedup),
                                        "--stats", str(args.out / "service-stats.json")],
                                       cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                       env={**os.environ, **broker.env("rover1"), **trace})
            procs.append(svc)
            print(f"soak: {args.minutes:g} min at x{args.speedup:g} ({sim_s:.0f} s simulated), {sum(counts.values())} "
                  f"faults scheduled: {counts}", flush=True)
            result["goals"] = asyncio.run(_drive(broker, args.minutes, rng, svc, samples))
            result["service_alive_at_end"] = svc.poll() is None
            result["sitl_alive_at_end"] = procs[1].poll() is None
        finally:
            end_all(list(reversed(procs)), grace_s=15.0)   # the service first: it says goodbye
    log_text = (args.out / "service.log").read_text(errors="replace")
    result["answered"] = {k: log_text.count(v) for k, v in ANSWERS.items()}
    if samples:
        base = samples[max(0, len(samples) // 10)][1]
        result["rss_kb"] = {"at_10pct": base, "last": samples[-1][1], "max": max(kb for _, kb in samples),
                            "growth_pct": round(100.0 * (samples[-1][1] - base) / base, 1),
                            **rss_trend(samples),
                            "every_minute": [kb for _, kb in samples[::6]]}
    sitl_stats = args.out / "sitl-stats.json"
    if sitl_stats.exists():
        result["sitl"] = {k: v for k, v in json.loads(sitl_stats.read_text()).items()
                          if k in ("collisions", "sim_s", "drift_frac", "guided_timeouts")}
    faults = args.out / "faults.json"
    if faults.exists():
        result["link"] = json.loads(faults.read_text())
    result["exit_code"] = svc.returncode
    (args.out / "soak.json").write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    print(json.dumps(result, indent=1, sort_keys=True))
    ok = (result.get("service_alive_at_end") and result.get("sitl_alive_at_end")
          # the trend's medians, not the one sample at 10 %, which falls in the dip after the
          # start-up peak (docs/reliability.md, Soak)
          and result.get("rss_kb", {}).get("median_growth_pct", 0) < 10
          and result.get("sitl", {}).get("collisions", 1) == 0)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
