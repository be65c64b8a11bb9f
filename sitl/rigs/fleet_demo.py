"""``make fleet-demo``: a broker, three SITL rovers in three worlds, three services, one operator.

    python -m sitl.rigs.fleet_demo [--speedup 10] [--out out/fleet-demo]

Every piece runs as it would on a real fleet, on loopback: the broker (mosquitto with the
shipped configs/mosquitto files and generated passwords, or amqtt where mosquitto is not
installed), ``rover-iba-sitl`` per rover, ``rover-iba --serve --mqtt ... --vehicle-id roverN``
per rover (credentials in its environment), and the operator's ``rover-iba-fleet goal``. It
prints the fleet table until every rover has reached its goal, then how long each took.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from rover_iba.fleet import FleetView
from rover_iba.mqtt.connection import make_client
from rover_iba.mqtt.protocol import ends_goal
from rover_iba.world import load_world
from sitl.links import free_udp_port
from sitl.rigs.mqtt_broker import ROOT, Broker, run_broker
from sitl.rigs.processes import end_all

FLEET = {"rover1": "paper", "rover2": "u-trap", "rover3": "clutter"}


def _start(cmd: list[str], log: Path, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    with open(log, "wb") as out:
        return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=out, env={**os.environ, **(env or {})})


async def _send_goals(broker: Broker, goals: dict[str, str]) -> None:
    """What an operator types: ``rover-iba-fleet goal roverN N,E`` for each rover."""
    for vid, gid in goals.items():
        g = load_world(ROOT / f"configs/worlds/{FLEET[vid]}.toml").goal
        cmd = ["rover-iba-fleet", "--mqtt", broker.url, "goal", vid, f"{g.x_m:g},{g.y_m:g}", "--id", gid]
        print("operator: " + " ".join(cmd))
        proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "rover_iba.fleet", *cmd[1:], cwd=ROOT,
                                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                                    env={**os.environ, **broker.env("operator")})
        out, _ = await proc.communicate()
        print("  " + out.decode(errors="replace").strip())


async def _watch(broker: Broker, goals: dict[str, str],
                 timeout_s: float) -> tuple[FleetView, dict[str, dict[str, float]]]:
    """Send the goals, then the table every two seconds until every rover's goal has ended;
    each goal's events by simulated time."""
    view = FleetView()
    times: dict[str, dict[str, float]] = {vid: {} for vid in goals}
    async with make_client(broker.login("operator"), "fleet-demo-watch", max_queued_incoming=10_000) as client:
        await client.subscribe("rover-iba/#", qos=1)
        await _send_goals(broker, goals)
        start = next_draw = time.monotonic()
        finished_at: float | None = None
        messages = client.messages.__aiter__()
        while time.monotonic() - start < timeout_s:
            with contextlib.suppress(TimeoutError):
                m = await asyncio.wait_for(messages.__anext__(), max(0.01, next_draw - time.monotonic()))
                payload = m.payload if isinstance(m.payload, bytes) else b""
                rover = view.feed(m.topic.value, payload, time.monotonic())
                if rover is not None and m.topic.value.endswith("/event"):
                    ev = json.loads(payload)
                    if ev.get("goal_id") == goals.get(rover.vehicle_id):
                        key = "end" if ends_goal(ev) else ev["event"]
                        times[rover.vehicle_id][key] = float(ev["t_s"])
                        if key == "end":
                            times[rover.vehicle_id]["end_" + ev["event"]] = float(ev["t_s"])
            if time.monotonic() >= next_draw:
                print(f"--- {time.monotonic() - start:5.1f} s\n{view.render(time.monotonic())}", flush=True)
                next_draw += 2.0
            if finished_at is None and all("end" in t for t in times.values()):
                finished_at = time.monotonic()
            if finished_at is not None and time.monotonic() - finished_at > 1.0:  # the states catch up
                print(f"--- {time.monotonic() - start:5.1f} s\n{view.render(time.monotonic())}", flush=True)
                break
    return view, times


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.fleet_demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=Path("out/fleet-demo"))
    p.add_argument("--timeout", type=float, default=180.0, help="wall seconds to wait for the goals")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    procs: list[subprocess.Popen[bytes]] = []
    with run_broker(args.out.resolve(), ("operator", *FLEET)) as broker:
        print(f"broker: {broker.kind} on {broker.url}" + (" (configs/mosquitto, generated passwords)"
                                                            if broker.kind == "mosquitto" else " (anonymous)"))
        try:
            for vid, world in FLEET.items():
                port = free_udp_port()
                procs.append(_start([sys.executable, "-m", "sitl.cli", "--world", f"configs/worlds/{world}.toml",
                                     "--no-tcp", "--out", f"udp:127.0.0.1:{port}", "--speedup", str(args.speedup),
                                     "--lidar-hz", "20", "--param", "INITIAL_MODE=4"], args.out / f"{vid}-sitl.log"))
                cmd = ["rover-iba", "--connect", f"udp:127.0.0.1:{port}", "--serve", "--mqtt", broker.url,
                       "--vehicle-id", vid, "--arm", "--speedup", str(args.speedup)]
                procs.append(_start([sys.executable, "-m", "rover_iba.cli", *cmd[1:]], args.out / f"{vid}.log",
                                    broker.env(vid)))
                print(f"{vid}: SITL on {world} (x{args.speedup:g}), service: {' '.join(cmd)}")
            asyncio.run(_wait_ready(broker, timeout_s=60.0))
            goals = {vid: f"{world}-goal" for vid, world in FLEET.items()}
            _, times = asyncio.run(_watch(broker, goals, args.timeout))
        finally:
            end_all(procs)
    print()
    ok = True
    for vid, t in times.items():
        end = next((k.removeprefix("end_") for k in t if k.startswith("end_")), None)
        took = f"{t['end'] - t['goal_accepted']:.1f} s simulated" if end and "goal_accepted" in t else "-"
        print(f"{vid} ({FLEET[vid]}): {end or 'no outcome'} in {took}")
        ok = ok and end == "reached"
    print(f"logs: {args.out}/")
    return 0 if ok else 1


async def _wait_ready(broker: Broker, timeout_s: float) -> None:
    ready: set[str] = set()
    async with make_client(broker.login("operator"), "fleet-demo-ready") as client:
        await client.subscribe("rover-iba/+/state", qos=0)
        messages = client.messages.__aiter__()
        deadline = time.monotonic() + timeout_s
        while ready != set(FLEET):
            m = await asyncio.wait_for(messages.__anext__(), max(0.1, deadline - time.monotonic()))
            with contextlib.suppress(ValueError, TypeError):
                if json.loads(m.payload if isinstance(m.payload, bytes) else b"").get("ready"):
                    ready.add(m.topic.value.split("/")[1])
    print(f"all {len(ready)} rovers ready")


if __name__ == "__main__":
    sys.exit(main())
