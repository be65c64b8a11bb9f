"""``make fleet-demo``: a broker, three SITL rovers in one yard, three services, one operator,
and the live fleet map.

    python -m sitl.rigs.fleet_demo [--speedup 5] [--out out/fleet-demo] [--no-map] [--open]
                                   [--screenshot PNG] [--linger S]

Every piece runs as it would on a real fleet, on loopback: the broker (mosquitto with the
shipped configs/mosquitto files and generated passwords, or amqtt where mosquitto is not
installed), ``rover-iba-sitl`` per rover, ``rover-iba --serve --mqtt ... --vehicle-id roverN``
per rover (credentials in its environment), the operator's ``rover-iba-fleet goal`` and
``rover-iba-fleet web`` (its URL and a generated login are printed; ``--open`` opens a browser
where there is a display). The three rovers share the paper's scene from different starts, each
in its own SITL, so they never see one another: their paths may cross. It prints the fleet table
until every rover has reached its goal, then how long each took. On a terminal it waits for
Enter before sending the goals (time to open the map) and again before ending.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import os
import secrets
import subprocess
import sys
import time
from pathlib import Path

from rover_iba.fleet import FleetView
from rover_iba.mqtt.connection import make_client
from rover_iba.mqtt.protocol import ends_goal
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import load_world, world_to_toml
from sitl.ports import free_udp_port
from sitl.rigs.mqtt_broker import ROOT, Broker, run_broker
from sitl.rigs.processes import end_all
from sitl.rigs.web_map import (
    WebMapProcess,
    browser_missing,
    launch_chromium,
    log_in,
    new_page,
    start_web_map,
    write_passwd,
)

# The paper's scene (two blocks in a 68 m x 40 m yard): few edges to ray-cast, so three SITLs fit
# on a busy 2-core machine beside the map (the clutter yard's 18 obstacles did not, under load).
YARD = "paper"
# start (north, east) and goal in the yard's local NED metres; each line crosses a block, all three
# reachable (rover-iba-bench on them)
FLEET = {"rover1": ((0.0, 0.0), (52.4, 0.0)), "rover2": ((0.0, -12.0), (52.0, 4.0)),
         "rover3": ((0.0, 12.0), (52.0, -4.0))}


def write_worlds(out: Path) -> dict[str, Path]:
    """The yard once per rover, with that rover's start and goal (the SITL starts it there)."""
    yard = load_world(ROOT / f"configs/worlds/{YARD}.toml")
    (out / "worlds").mkdir(parents=True, exist_ok=True)
    paths = {}
    for vid, ((sn, se), (gn, ge)) in FLEET.items():
        world = dataclasses.replace(yard, name=f"{YARD}-{vid}", start=Pose2D(sn, se, 0.0), goal=Point2D(gn, ge))
        paths[vid] = out / "worlds" / f"{vid}.toml"
        paths[vid].write_text(world_to_toml(world))
    return paths


def _start(cmd: list[str], log: Path, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    with open(log, "wb") as out:
        return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=out, env={**os.environ, **(env or {})})


async def _send_goals(broker: Broker, goals: dict[str, str]) -> None:
    """What an operator types: ``rover-iba-fleet goal roverN N,E`` for each rover."""
    for vid, gid in goals.items():
        gn, ge = FLEET[vid][1]
        cmd = ["rover-iba-fleet", "--mqtt", broker.url, "goal", vid, f"{gn:g},{ge:g}", "--id", gid]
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
    # 5: watchable on the map, and what a 2-core machine holds with a browser open beside it
    p.add_argument("--speedup", type=float, default=5.0)
    p.add_argument("--out", type=Path, default=Path("out/fleet-demo"))
    p.add_argument("--timeout", type=float, default=240.0, help="wall seconds to wait for the goals")
    p.add_argument("--no-map", action="store_true", help="without rover-iba-fleet web")
    p.add_argument("--open", action="store_true", help="open the map in a browser (needs a display)")
    p.add_argument("--screenshot", type=Path, help="save the map as a PNG when all have arrived (needs chromium)")
    p.add_argument("--linger", type=float, default=0.0, help="keep everything up this many seconds at the end")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    interactive = sys.stdin.isatty()
    procs: list[subprocess.Popen[bytes]] = []
    web: WebMapProcess | None = None
    worlds = write_worlds(args.out.resolve())
    with run_broker(args.out.resolve(), ("operator", *FLEET)) as broker:
        print(f"broker: {broker.kind} on {broker.url}" + (" (configs/mosquitto, generated passwords)"
                                                            if broker.kind == "mosquitto" else " (anonymous)"))
        try:
            for vid, world in worlds.items():
                port = free_udp_port()
                procs.append(_start([sys.executable, "-m", "sitl.cli", "--world", str(world),
                                     "--no-tcp", "--out", f"udp:127.0.0.1:{port}", "--speedup", str(args.speedup),
                                     "--param", "INITIAL_MODE=4"], args.out / f"{vid}-sitl.log"))
                cmd = ["rover-iba", "--connect", f"udp:127.0.0.1:{port}", "--serve", "--mqtt", broker.url,
                       "--vehicle-id", vid, "--arm", "--speedup", str(args.speedup)]
                procs.append(_start([sys.executable, "-m", "rover_iba.cli", *cmd[1:]], args.out / f"{vid}.log",
                                    broker.env(vid)))
                print(f"{vid}: SITL in the {YARD} yard from N{FLEET[vid][0][0]:g} E{FLEET[vid][0][1]:g} "
                      f"(x{args.speedup:g}), service: {' '.join(cmd)}")
            if not args.no_map:
                web = _start_map(broker, args.out.resolve(), args.open)
            asyncio.run(_wait_ready(broker, timeout_s=60.0))
            if interactive and web is not None:
                input("press Enter to send the goals ")
            goals = {vid: f"{vid}-goal" for vid in FLEET}
            _, times = asyncio.run(_watch(broker, goals, args.timeout))
            if args.screenshot and web is not None:
                _screenshot(web.url, args.out.resolve(), args.screenshot)
            if interactive and web is not None:
                input(f"all done; the map stays at {web.url} until you press Enter ")
            elif args.linger > 0:
                time.sleep(args.linger)
        finally:
            if web is not None:
                web.stop()
            end_all(procs)
    print()
    ok = True
    for vid, t in times.items():
        end = next((k.removeprefix("end_") for k in t if k.startswith("end_")), None)
        took = f"{t['end'] - t['goal_accepted']:.1f} s simulated" if end and "goal_accepted" in t else "-"
        print(f"{vid}: {end or 'no outcome'} in {took}")
        ok = ok and end == "reached"
    print(f"logs: {args.out}/")
    return 0 if ok else 1


DEMO_USER = "demo"


def _start_map(broker: Broker, out: Path, open_browser: bool) -> WebMapProcess:
    """``rover-iba-fleet web`` with the yard drawn under the rovers and a login made for this run."""
    password = secrets.token_urlsafe(9)
    passwd = write_passwd(out / "web.passwd", DEMO_USER, password)
    web = start_web_map(broker, out, "--passwd", str(passwd), "--world", str(ROOT / f"configs/worlds/{YARD}.toml"))
    (out / "web.login").write_text(f"{DEMO_USER}\n{password}\n")
    os.chmod(out / "web.login", 0o600)
    print(f"fleet map: {web.url}  (log in as {DEMO_USER} / {password}; also in {out / 'web.login'})")
    if open_browser:
        import webbrowser
        if not webbrowser.open(web.url):
            print("fleet map: no browser could be opened here; open the URL above yourself")
    return web


def _screenshot(url: str, out: Path, path: Path) -> None:
    why = browser_missing()
    if why:
        print(f"fleet map: no screenshot ({why})")
        return
    user, password = (out / "web.login").read_text().split()

    async def shoot() -> None:
        from playwright.async_api import async_playwright
        async with async_playwright() as pw:
            browser = await launch_chromium(pw)
            try:
                page = await new_page(browser)
                await log_in(page, url, user, password)
                await page.wait_for_function("Object.keys(window.fleetMap.drawn).length >= 3", timeout=30_000)
                await page.wait_for_timeout(1000)
                await page.screenshot(path=str(path))
            finally:
                await browser.close()
    asyncio.run(shoot())
    print(f"fleet map: screenshot {path}")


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
