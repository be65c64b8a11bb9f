"""The fleet map under load: N fake rovers on a real broker, the map's server, a real browser.

    python -m sitl.rigs.fleet_map_bench [--rovers 10] [--state-hz 5] [--scan-hz 2] [--seconds 60]
                                        [--out out/fleet-map-bench]

A publisher process logs in as each fake rover (its own broker account, as the ACL wants) and
publishes what a rover-iba bridge would: state at ``--state-hz`` (retained), a 72-point scan at
``--scan-hz``, an online flag, an obstacle event when the planner mode changes. Each rover drives
a circle and changes mode every few seconds. Its state's ``t_s`` is wall time since an epoch this
script chose, so the page's timestamps turn into broker-to-screen latency: the page records, for
every state it applied, the wall time of the animation frame that drew it
(``performance.timeOrigin + performance.now()``), and latency is that minus ``epoch + t_s``.

``rover-iba-fleet web`` runs as its own process; its CPU time (utime + stime from /proc) over
the measured window and its resident memory (VmRSS at the end, VmHWM the peak) are read by PID.
Publisher, broker, server and Chromium share this machine's cores: the figures are this
machine's, under this load, and are printed as a Markdown section for docs/fleet-map.md.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sitl.rigs.mqtt_broker import ROOT, run_broker
from sitl.rigs.processes import end_all
from sitl.rigs.web_map import browser_missing, launch_chromium, log_in, new_page, start_web_map, write_passwd

LOGINS_ENV = "ROVER_IBA_BENCH_LOGINS"   # {user: password} for the publisher, never on its command line
USER, PASSWORD = "bench", "fleet map benchmark"


def _scan_points(x: float, y: float, t: float) -> list[list[float]]:
    """72 returns on a ring of walls around the rover, wobbling a little so each scan differs."""
    return [[round(x + (6.0 + math.sin(t + i)) * math.cos(i * math.pi / 36), 2),
             round(y + (6.0 + math.sin(t + i)) * math.sin(i * math.pi / 36), 2)] for i in range(72)]


async def _fake_rover(url_host: str, port: int, vid: str, password: str, epoch: float, state_hz: float,
                      scan_hz: float, seconds: float, index: int, counts: dict[str, int]) -> None:
    from rover_iba.mqtt.connection import BrokerAddress, BrokerLogin, make_client
    from rover_iba.mqtt.protocol import Topics
    topics = Topics.for_vehicle(vid)
    login = BrokerLogin(BrokerAddress(False, url_host, port), vid, password)
    modes = ("motion_to_goal", "follow_left", "motion_to_goal", "follow_right")
    async with make_client(login, f"bench-{vid}") as client:
        await client.publish(topics.online, b"true", qos=1, retain=True)
        start = time.monotonic()
        next_state = next_scan = start
        mode = ""
        while (now := time.monotonic()) - start < seconds:
            t = now - start
            angle = 0.05 * t + index
            x, y = 30.0 * index + 10.0 * math.cos(angle), 10.0 * math.sin(angle)
            if now >= next_state:
                new_mode = modes[int(t / 4.0 + index) % len(modes)]
                if new_mode != mode and new_mode.startswith("follow"):
                    event = {"event": "obstacle", "goal_id": f"{vid}-g", "t_s": time.time() - epoch,
                             "side": new_mode.removeprefix("follow_"), "nearest_m": 1.2}
                    await client.publish(topics.event, json.dumps(event), qos=1)
                    counts["events"] += 1
                mode = new_mode
                state = {"t_s": round(time.time() - epoch, 4), "x_m": round(x, 3), "y_m": round(y, 3),
                         "lat_deg": None, "lon_deg": None,
                         "heading_deg": round(math.degrees(angle + math.pi / 2) % 360, 2),
                         "speed_mps": 0.5, "mode": "GUIDED", "armed": True, "planner": "iba", "planner_mode": mode,
                         "goal": {"id": f"{vid}-g", "x_m": 30.0 * index, "y_m": 40.0}, "paused": False,
                         "nearest_obstacle_m": 5.0, "link_ok": True, "ready": True}
                await client.publish(topics.state, json.dumps(state), qos=0, retain=True)
                counts["states"] += 1
                next_state += 1.0 / state_hz
            if now >= next_scan:
                scan = {"t_s": round(time.time() - epoch, 4), "x_m": round(x, 2), "y_m": round(y, 2),
                        "heading_deg": 0.0, "max_range_m": 12.0, "beams": 72, "returns": 72, "step": 1,
                        "points": _scan_points(x, y, t)}
                payload = json.dumps(scan, separators=(",", ":"))
                counts["scan_bytes"] = max(counts["scan_bytes"], len(payload))
                await client.publish(topics.scan, payload, qos=0)
                counts["scans"] += 1
                next_scan += 1.0 / scan_hz
            await asyncio.sleep(max(0.0, min(next_state, next_scan) - time.monotonic()))
        await client.publish(topics.online, b"false", qos=1, retain=True)


def publish(args: argparse.Namespace) -> int:
    logins: dict[str, str] = json.loads(os.environ[LOGINS_ENV])
    counts = {"states": 0, "scans": 0, "events": 0, "scan_bytes": 0}

    async def run() -> None:
        stop = asyncio.Event()
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
        rovers = [asyncio.create_task(_fake_rover("127.0.0.1", args.port, vid, logins.get(vid, ""), args.epoch,
                                                  args.state_hz, args.scan_hz, args.seconds, i, counts))
                  for i, vid in enumerate(sorted(logins))]
        await asyncio.wait([*rovers, asyncio.create_task(stop.wait())], return_when=asyncio.FIRST_COMPLETED)
        for task in rovers:
            task.cancel()
        await asyncio.gather(*rovers, return_exceptions=True)
    t0 = time.monotonic()
    asyncio.run(run())
    print(json.dumps({**counts, "seconds": time.monotonic() - t0}), flush=True)
    return 0


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime


def _memory_kb(pid: int) -> dict[str, int]:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


async def _watch_page(url: str, seconds: float, warmup_s: float, rovers: int,
                      window: Callable[[str], None]) -> dict[str, Any]:
    """Log in, wait until every rover is drawn and ``warmup_s`` more, then record ``seconds``;
    ``window("start")`` and ``window("end")`` mark the measured span for the CPU reading."""
    from playwright.async_api import async_playwright
    async with async_playwright() as pw:
        browser = await launch_chromium(pw)
        try:
            page = await new_page(browser)
            await log_in(page, url, USER, PASSWORD)
            await page.wait_for_function(f"Object.keys(window.fleetMap.drawn).length >= {rovers}", timeout=60_000)
            await asyncio.sleep(warmup_s)
            await page.evaluate("window.fleetMap.samples.length = 0")
            frames0 = await page.evaluate("window.fleetMap.frames")
            window("start")
            t0 = time.monotonic()
            await asyncio.sleep(seconds)
            window("end")
            samples = await page.evaluate("window.fleetMap.samples")
            frames = await page.evaluate("window.fleetMap.frames") - frames0
            errors = await page.evaluate("window.fleetMap.errors")
            return {"samples": samples, "frames": frames, "window_s": time.monotonic() - t0, "errors": errors}
        finally:
            await browser.close()


def measure(args: argparse.Namespace) -> int:
    why = browser_missing()
    if why:
        print(f"fleet_map_bench: {why}", file=sys.stderr)
        return 2
    out: Path = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    vids = tuple(f"bench{i:02d}" for i in range(1, args.rovers + 1))
    epoch = time.time()
    warmup_s = 8.0
    with run_broker(out, ("operator", *vids)) as broker:
        passwd = write_passwd(out / "web.passwd", USER, PASSWORD)
        web = start_web_map(broker, out, "--passwd", str(passwd))
        publisher = subprocess.Popen(
            [sys.executable, "-m", "sitl.rigs.fleet_map_bench", "--publish", "--port", str(broker.port),
             "--epoch", repr(epoch), "--state-hz", str(args.state_hz), "--scan-hz", str(args.scan_hz),
             "--seconds", str(args.seconds + warmup_s + 120.0)], cwd=ROOT, stdout=subprocess.PIPE,
            env={**os.environ, LOGINS_ENV: json.dumps({v: broker.passwords.get(v, "") for v in vids})})
        cpu: dict[str, float] = {}

        def window(mark: str) -> None:
            cpu[mark], cpu[f"{mark}_t"] = _cpu_s(web.proc.pid), time.monotonic()
        try:
            page = asyncio.run(_watch_page(web.url, args.seconds, warmup_s, args.rovers, window))
            memory = _memory_kb(web.proc.pid)
        finally:
            web.stop()
            end_all([publisher], grace_s=60.0)   # SIGTERM: it stops publishing and prints its counts
        published = json.loads(publisher.stdout.read().decode() or "{}") if publisher.stdout else {}
    latencies = [s["drawn_ms"] / 1000.0 - (epoch + s["t_s"]) for s in page["samples"]]
    cpu_window = cpu["end_t"] - cpu["start_t"]
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "rovers": args.rovers, "state_hz": args.state_hz, "scan_hz": args.scan_hz,
        "window_s": round(page["window_s"], 1), "states_drawn": len(latencies),
        "states_sent": round(args.rovers * args.state_hz * args.seconds),
        "frames_per_s": round(page["frames"] / page["window_s"], 1), "page_errors": page["errors"],
        "latency_s": {"p50": _percentile(latencies, 0.5), "p95": _percentile(latencies, 0.95),
                      "p99": _percentile(latencies, 0.99), "max": max(latencies),
                      "mean": statistics.fmean(latencies)} if latencies else {},
        "server_cpu_pct": round(100.0 * (cpu["end"] - cpu["start"]) / cpu_window, 2),
        "server_cpu_window_s": round(cpu_window, 1),
        "server_rss_mb": round(memory.get("VmRSS", 0) / 1024, 1),
        "server_peak_rss_mb": round(memory.get("VmHWM", 0) / 1024, 1),
        "published": published, "load_average": os.getloadavg(),
    }
    (out / "fleet-map-bench.json").write_text(json.dumps(result, indent=2))
    (out / "fleet-map-bench.md").write_text(_markdown(result))
    print(_markdown(result))
    return 0


def _markdown(r: dict[str, Any]) -> str:
    lat = r["latency_s"]
    ms = {k: f"{1000 * v:.0f}" for k, v in lat.items()}
    pub = r["published"]
    return "\n".join([
        f"Measured by `python -m sitl.rigs.fleet_map_bench` on this machine ({r['machine']}; load average "
        f"{r['load_average'][0]:.1f} at the end): {r['rovers']} fake rovers publishing state at {r['state_hz']:g} Hz "
        f"and a 72-point scan at {r['scan_hz']:g} Hz (largest {pub.get('scan_bytes', '?')} bytes) through mosquitto, "
        f"`rover-iba-fleet web` and one logged-in page in headless Chromium, all on the same cores, measured over "
        f"{r['window_s']:g} s.",
        "",
        "| figure | value |",
        "|---|---|",
        f"| broker to screen, median | {ms.get('p50', '–')} ms |",
        f"| broker to screen, p95 / p99 / max | {ms.get('p95', '–')} / {ms.get('p99', '–')} / "
        f"{ms.get('max', '–')} ms |",
        f"| states drawn / sent in the window | {r['states_drawn']} / {r['states_sent']} |",
        f"| page frames per second | {r['frames_per_s']:g} |",
        f"| server CPU (utime + stime over {r['server_cpu_window_s']:g} s) | {r['server_cpu_pct']:.1f} % of one core |",
        f"| server memory, resident at the end / peak | {r['server_rss_mb']:g} MB / {r['server_peak_rss_mb']:g} MB |",
        f"| page script errors | {r['page_errors']} |",
        "",
        "Broker to screen: from the publisher's wall clock just before it hands a state to its MQTT client, to the "
        "wall time of the browser's animation frame that drew it (`performance.timeOrigin + performance.now()`).",
        "",
    ])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.fleet_map_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--rovers", type=int, default=10)
    p.add_argument("--state-hz", type=float, default=5.0)
    p.add_argument("--scan-hz", type=float, default=2.0)
    p.add_argument("--seconds", type=float, default=60.0, help="the measured window")
    p.add_argument("--out", type=Path, default=Path("out/fleet-map-bench"))
    p.add_argument("--publish", action="store_true", help=argparse.SUPPRESS)   # the publisher process
    p.add_argument("--port", type=int, help=argparse.SUPPRESS)
    p.add_argument("--epoch", type=float, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if not (1 <= args.rovers <= 99 and 0 < args.state_hz <= 20 and 0 < args.scan_hz <= 2 and args.seconds > 0):
        p.error("rovers 1-99, state-hz 0-20, scan-hz 0-2, seconds > 0")
    return publish(args) if args.publish else measure(args)


if __name__ == "__main__":
    sys.exit(main())
