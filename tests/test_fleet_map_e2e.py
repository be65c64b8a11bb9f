"""The fleet map in a real browser: headless Chromium (Debian's package) driven by Playwright,
``rover-iba-fleet web`` as a process, a real broker, and for the first test two SITL rovers with
their services. Skipped, with the reason, where there is no chromium or no playwright.

What a person at the page would check: both rovers where their MQTT state says, what they
sense drawn around them, the planner's mode as it changes, a goal clicked on the map reached,
a refused goal's reason, a screenshot that is not blank; and that hostile payloads on the
broker neither break the page nor run in it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import io
import json
import math
import os
import shutil
import struct
import time
import zlib
from pathlib import Path
from typing import Any

import pytest

from rover_iba.mavlink.geodesy import ned_from_latlon
from rover_iba.types import Pose2D
from rover_iba.world import load_world, world_to_toml
from sitl.rigs.web_map import browser_missing, launch_chromium, log_in, new_page, start_web_map
from sitl.rigs.web_map import write_passwd as make_passwd
from tests.broker_process import ROOT, Broker, Operator, run_broker
from tests.sitl_process import ServiceProcess, free_udp_port, run_sitl, start_service
from tests.timing import measured_once

pytestmark = [pytest.mark.slow, pytest.mark.skipif(browser_missing() is not None, reason=str(browser_missing()))]
NOMINAL = 5.0   # x5.0 on an idle machine, for 2 rover(s) at once (tests/timing.py)


speedup = measured_once(NOMINAL, runs=2)
USER, PASSWORD = "alice", "fleet map test password"
STATUS_RGB = {"to_goal": (0x2E, 0x9E, 0x44), "follow_left": (0xE0, 0x7B, 0x00), "follow_right": (0x8E, 0x44, 0xAD),
              "leaving": (0x17, 0xA2, 0xB8), "idle": (0x7F, 0x8C, 0x8D), "stopped": (0xC0, 0x39, 0x2B),
              "starting": (0x5D, 0x6D, 0x7E)}
SCAN_RGB = (0xD1, 0x0F, 0x2F)

# what was drawn for each rover, and the canvas pixel under its glyph, read in one go (no frame between)
READ_DRAWN = """() => {
  const c = document.getElementById('map'), ctx = c.getContext('2d'), k = c.width / c.clientWidth;
  const out = {};
  for (const [id, d] of Object.entries(window.fleetMap.drawn)) {
    const p = ctx.getImageData(Math.round(d.sx * k), Math.round(d.sy * k), 1, 1).data;
    out[id] = {...d, pixel: [p[0], p[1], p[2]]};
  }
  return out;
}"""
CANVAS_STATE = """() => {
  const c = document.getElementById('map'), ctx = c.getContext('2d');
  return {width: c.width, height: c.height, css: [c.clientWidth, c.clientHeight], dpr: window.devicePixelRatio,
          lost: ctx.isContextLost ? ctx.isContextLost() : null, frames: window.fleetMap.frames,
          camera: window.fleetMap.camera()};
}"""
READ_SCAN = """(id) => {
  const c = document.getElementById('map'), ctx = c.getContext('2d'), k = c.width / c.clientWidth;
  const r = window.fleetMap.rovers().find((r) => r.id === id);
  return r.scan.map(([n, e]) => {
    const [x, y] = window.fleetMap.project(n, e);
    const p = ctx.getImageData(Math.round(x * k), Math.round(y * k), 1, 1).data;
    return {n, e, pixel: [p[0], p[1], p[2]]};
  });
}"""


def _hex(colour: str) -> tuple[int, int, int]:
    return int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16)


def _world_with_start(tmp_path: Path, name: str, north_m: float, east_m: float) -> Path:
    world = load_world(ROOT / "configs/worlds/single-block.toml")
    path = tmp_path / f"{name}.toml"
    path.write_text(world_to_toml(dataclasses.replace(world, start=Pose2D(north_m, east_m, 0.0))))
    return path


def _config_with_geofence(tmp_path: Path, radius_m: float) -> Path:
    text = (ROOT / "configs/rover.toml").read_text()
    text = text.replace('layout = "sensors/lidar72.toml"', f'layout = "{ROOT / "configs/sensors/lidar72.toml"}"')
    path = tmp_path / "geofenced.toml"
    path.write_text(text + f"\n[mqtt]\ngeofence_radius_m = {radius_m}\n")
    return path


def _nonblank(png: bytes) -> tuple[int, float]:
    """Distinct colours and brightness spread of a screenshot."""
    import matplotlib.image
    import numpy as np
    img = matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]
    flat = (img.reshape(-1, 3) * 255).astype(np.uint8)
    return len(np.unique(flat, axis=0)), float(img.std())


def _save_screenshot(png: bytes, tmp_path: Path) -> Path:
    path = tmp_path / "fleet-map.png"
    path.write_bytes(png)
    if os.environ.get("ROVER_IBA_SCREENSHOT"):   # how docs/img/fleet-map.png is made
        shutil.copy(path, os.environ["ROVER_IBA_SCREENSHOT"])
    return path


def _measured_speedup(op: Operator, vid: str) -> float:
    """Simulated seconds per wall second, from the states heard (never assumed)."""
    states = [h for h in op.heard if h.topic == f"rover-iba/{vid}/state" and isinstance(h.doc, dict)
              and isinstance(h.doc.get("t_s"), float | int)]
    first, last = states[0], states[-1]
    return (last.doc["t_s"] - first.doc["t_s"]) / max(1e-6, last.t - first.t)


async def _wait(what: str, check: Any, timeout_s: float, every_s: float = 0.1) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = await check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s:.0f} s")
        await asyncio.sleep(every_s)


def test_the_map_shows_two_sitl_rovers_and_a_clicked_goal_is_reached(tmp_path: Path) -> None:
    ports = {"rover1": free_udp_port(), "rover2": free_udp_port()}
    worlds = {"rover1": _world_with_start(tmp_path, "rover1", 0.0, 0.0),
              "rover2": _world_with_start(tmp_path, "rover2", 0.0, -9.0)}
    passwd = make_passwd(tmp_path / "web.passwd", USER, PASSWORD)
    services: list[ServiceProcess] = []
    with run_broker(tmp_path, ("operator", "rover1", "rover2")) as broker, \
            run_sitl(tmp_path, "--param", "INITIAL_MODE=4", "--out", f"udp:127.0.0.1:{ports['rover1']}", "--no-tcp",
                     world=str(worlds["rover1"]), speedup=speedup()), \
            run_sitl(tmp_path, "--param", "INITIAL_MODE=4", "--out", f"udp:127.0.0.1:{ports['rover2']}", "--no-tcp",
                     world=str(worlds["rover2"]), speedup=speedup()):
        for vid, extra in (("rover1", ()), ("rover2", ("--config", str(_config_with_geofence(tmp_path, 6.0))))):
            services.append(start_service(tmp_path, f"udp:127.0.0.1:{ports[vid]}", "--serve", "--mqtt", broker.url,
                                          "--vehicle-id", vid, "--arm", *extra, speedup=speedup(), env=broker.env(vid)))
        web = start_web_map(broker, tmp_path, "--passwd", str(passwd), "--world", str(worlds["rover1"]))
        try:
            asyncio.run(_drive_through_the_page(broker, web.url, tmp_path))
        finally:
            code = web.stop()
            for svc in services:
                svc.stop()
        assert code == 0, web.log()[-2000:]


async def _drive_through_the_page(broker: Broker, url: str, tmp_path: Path) -> None:
    from playwright.async_api import async_playwright

    async with Operator(broker.login(), "map-test") as op, async_playwright() as pw:
        for vid in ("rover1", "rover2"):
            await op.wait_for(f"rover-iba/{vid}/state", lambda d: d.get("ready") is True, 60.0)
        browser = await launch_chromium(pw)
        try:
            page = await new_page(browser)
            problems: list[str] = []
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            await log_in(page, url, USER, PASSWORD)
            canvas = await page.locator("#map").bounding_box()
            assert canvas is not None

            async def rovers() -> dict[str, Any]:
                return {r["id"]: r for r in await page.evaluate("window.fleetMap.rovers()")}

            await _wait("both rovers drawn", lambda: page.evaluate(
                "Object.keys(window.fleetMap.drawn).length === 2"), 30.0)
            achieved = _measured_speedup(op, "rover1")
            # a loaded machine may run the SITL slower than asked, even slower than real time: the
            # windows below scale with what it achieved; a clock that stood still is a failure
            assert achieved > 0.0, f"the rover's state clock did not advance ({speedup():g}x asked)"
            sim = 1.0 / achieved   # wall seconds per simulated second, as measured

            # 1. where each rover is drawn matches its MQTT state, within one update (state_rate_hz 4)
            for _ in range(5):
                t_read = time.monotonic()
                drawn = await page.evaluate(READ_DRAWN)
                await asyncio.sleep(0.5)   # the operator's client may hear the newest state after the page
                for vid in ("rover1", "rover2"):
                    d = drawn[vid]
                    heard = [h for h in op.heard if h.topic == f"rover-iba/{vid}/state"]
                    before = [h.doc["t_s"] for h in heard if h.t <= t_read]
                    match = next(h.doc for h in heard if h.doc["t_s"] == d["t_s"])
                    assert d["t_s"] >= before[-2], f"{vid}: page shows t_s {d['t_s']}, the broker had {before[-3:]}"
                    assert (d["x_m"], d["y_m"]) == (match["x_m"], match["y_m"])
                    assert tuple(d["pixel"]) == _hex(d["colour"]), f"{vid}'s glyph is not on the canvas there"
            r2 = (await page.evaluate(READ_DRAWN))["rover2"]
            assert abs(r2["y_m"] + 9.0) < 0.3, "rover2 starts 9 m west"

            # 2. what each senses (rover1 the block's south face 10 m ahead, rover2 the yard's west and
            # south walls) is drawn where it is
            world = load_world(ROOT / "configs/worlds/single-block.toml")
            for vid in ("rover1", "rover2"):
                await _wait(f"{vid}'s scan", lambda vid=vid: page.evaluate(
                    f"window.fleetMap.rovers().find((r) => r.id === '{vid}').scan.length > 5"), 20.0)
                points = await page.evaluate(READ_SCAN, vid)
                scans = [h.doc["points"] for h in op.heard if h.topic == f"rover-iba/{vid}/scan"]
                assert [[p["n"], p["e"]] for p in points] in scans, f"the page draws a scan {vid} published"
                # on a surface of the world, but for the beam width: a 5-degree beam reports its nearest
                # return at its centre bearing, up to range x sin(2.5 deg) off a slanted wall (both stand still)
                here = (await rovers())[vid]["s"]
                for p in points:
                    reach = math.hypot(p["n"] - here["x_m"], p["e"] - here["y_m"])
                    assert world.solids.surface_distance(p["n"], p["e"]) < 0.05 + 0.05 * reach, (vid, p)
                red = [p for p in points if tuple(p["pixel"]) == SCAN_RGB]
                assert len(red) >= 0.8 * len(points), f"{vid}: {len(red)} of {len(points)} scan points red"

            # 3. select rover1 on the map, arm a goal, click the world's goal behind the block
            r1 = (await page.evaluate(READ_DRAWN))["rover1"]
            await page.mouse.click(canvas["x"] + r1["sx"], canvas["y"] + r1["sy"])
            await _wait("rover1 selected", lambda: page.locator(".card.selected[data-rover=rover1]").count(), 5.0)
            await page.click("#goal-arm")
            gx, gy = await page.evaluate("window.fleetMap.project(25.0, 0.0)")
            t_click = time.monotonic()
            await page.mouse.click(canvas["x"] + gx, canvas["y"] + gy)
            accepted = await op.wait_for("rover-iba/rover1/event", lambda d: d["event"] == "goal_accepted", 15.0,
                                         t_click)
            gid = accepted.doc["goal_id"]
            assert gid.startswith("web-")
            assert math.hypot(accepted.doc["x_m"] - 25.0, accepted.doc["y_m"]) < 0.2
            await _wait("the ack shown", lambda: page.locator("#requests li.accepted", has_text=gid).count(), 15.0)

            # 4. the mode label changes when rover1 meets the block; the reached event shows
            labels: list[str] = []
            screenshot: bytes | None = None
            deadline = time.monotonic() + max(90.0, 200.0 * sim)
            while time.monotonic() < deadline:
                status, card = await page.evaluate("""() => [
                    window.fleetMap.rovers().find((r) => r.id === 'rover1').st,
                    document.querySelector('.card[data-rover=rover1] .status').textContent]""")
                assert card == status[1], "the card says what the map says"
                if not labels or labels[-1] != status[0]:
                    labels.append(status[0])
                if status[0].startswith("follow") and screenshot is None:
                    await asyncio.sleep(1.0)   # a few more scans and trail points for the picture
                    screenshot = await page.screenshot()
                if await page.locator("#events li", has_text=f"rover1 reached {gid}").count():
                    break
                await asyncio.sleep(0.1)
            else:
                raise AssertionError(f"no reached event shown; labels seen {labels}; {problems}")
            assert "to_goal" in labels and any(k.startswith("follow") for k in labels), labels
            assert labels.index("to_goal") < next(i for i, k in enumerate(labels) if k.startswith("follow"))
            await op.wait_for("rover-iba/rover1/event", lambda d: d["event"] == "reached" and d["goal_id"] == gid, 5.0)

            # 5. a goal outside rover2's 6 m geofence: refused, and the page says why
            await page.click(".card[data-rover=rover2]")
            await page.click("#goal-arm")
            fx, fy = await page.evaluate("window.fleetMap.project(20.0, -9.0)")
            await page.mouse.click(canvas["x"] + fx, canvas["y"] + fy)
            refused = await op.wait_for("rover-iba/rover2/ack", lambda d: d["accepted"] is False, 15.0)
            assert refused.doc["reason"].startswith("outside the geofence")
            shown = page.locator("#requests li.refused", has_text=refused.doc["id"])
            await _wait("the refusal shown", shown.count, 15.0)
            assert refused.doc["reason"] in (await shown.text_content() or "")
            await page.click("#cmd-resume")
            no_goal = page.locator("#requests li.refused", has_text="no goal to resume")
            await _wait("resume refused", no_goal.count, 15.0)

            # 5b. the same in the lat/lon view: the goal goes out as lat/lon, and the rover's geofence
            # reason gives the distance it made of it, which matches the click's through ArduPilot's
            # flat-earth conversion about home
            await page.click("#view-latlon")
            await page.click("#goal-arm")
            t_ll = time.monotonic()
            await page.mouse.click(canvas["x"] + fx + 40, canvas["y"] + fy)
            sent = await op.wait_for("rover-iba/rover2/goal", lambda d: "lat_deg" in d, 15.0, t_ll)
            ll_refused = await op.wait_for("rover-iba/rover2/ack", lambda d: d["id"] == sent.doc["id"], 15.0)
            home = load_world(ROOT / "configs/worlds/single-block.toml").home
            north, east = ned_from_latlon(home.lat_deg, home.lon_deg, sent.doc["lat_deg"], sent.doc["lon_deg"])
            said_m = float(ll_refused.doc["reason"].split("outside the geofence: ")[1].split(" m ")[0])
            assert abs(said_m - math.hypot(north, east)) < 1.0, (ll_refused.doc, north, east)
            ll_shown = page.locator("#requests li.refused", has_text=sent.doc["id"])
            await _wait("the lat/lon refusal shown", ll_shown.count, 15.0)
            await page.click("#view-local")

            # 6. the picture
            assert screenshot is not None
            _save_screenshot(screenshot, tmp_path)
            colours, spread = _nonblank(screenshot)
            assert colours > 200 and spread > 0.05, (colours, spread)
            assert await page.evaluate("window.fleetMap.errors") == 0 and problems == []
        finally:
            await browser.close()


HOSTILE_ACL = "user mallory\ntopic readwrite rover-iba/#"
PWNED = "window.__pwned"


def test_hostile_payloads_never_break_the_page_or_run_in_it(tmp_path: Path) -> None:
    passwd = make_passwd(tmp_path / "web.passwd", USER, PASSWORD)
    with run_broker(tmp_path, ("operator", "mallory"), acl_extra=HOSTILE_ACL) as broker:
        web = start_web_map(broker, tmp_path, "--passwd", str(passwd), "--tiles", "http://tiles.test/{z}/{x}/{y}.png",
                            "--tiles-attribution", "<b>tiles</b> for the test")
        try:
            asyncio.run(_attack(broker, web.url))
        finally:
            code = web.stop()
        assert code == 0 and "Traceback" not in web.log(), web.log()[-3000:]


def _tile_of(lat: float, lon: float, z: int) -> tuple[int, int]:
    """The OpenStreetMap slippy-map tile holding a point (wiki.openstreetmap.org/wiki/Slippy_map_tilenames)."""
    n = 2 ** z
    phi = math.radians(lat)
    return int((lon + 180.0) / 360.0 * n), int((1.0 - math.asinh(math.tan(phi)) / math.pi) / 2.0 * n)


async def _attack(broker: Broker, url: str) -> None:
    from playwright.async_api import async_playwright

    script = f"<img src=x onerror=\"{PWNED}=1\"><script>{PWNED}=2</script>"
    good = {"t_s": 1.0, "x_m": 3.0, "y_m": 4.0, "lat_deg": -35.3632, "lon_deg": 149.1652, "heading_deg": 45.0,
            "speed_mps": 0.0, "mode": "HOLD", "armed": False, "planner": "iba", "planner_mode": "idle",
            "goal": None, "paused": False, "nearest_obstacle_m": None, "link_ok": True, "ready": True}
    async with Operator(broker.login("mallory"), "mallory") as mallory, async_playwright() as pw:
        browser = await launch_chromium(pw)
        try:
            page = await new_page(browser)
            problems: list[str] = []
            dialogs: list[str] = []
            tiles: list[str] = []
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.on("dialog", lambda d: dialogs.append(d.message))

            async def tile(route: Any) -> None:
                tiles.append(route.request.url)
                await route.fulfill(status=200, content_type="image/png", body=_PNG)
            await page.route("http://tiles.test/**", tile)
            await log_in(page, url, USER, PASSWORD)
            t = "rover-iba/{}/{}"
            attacks: list[tuple[str, bytes | str | dict[str, Any]]] = [
                (t.format("rover1", "state"), b"{not json"),
                (t.format("rover1", "state"), b'{"x_m": NaN, "y_m": Infinity}'),
                (t.format("rover1", "state"), b"[" * 1500),
                (t.format("rover1", "state"), b"\xff\xfe\x00"),
                (t.format("rover1", "state"), "x" * 1900),
                (t.format("rover1", "scan"), {"points": [["a", 1], [1e308, 2], [1, 2, 3], None] * 50}),
                (t.format("rover1", "online"), b"maybe"),
                (t.format(script.replace("/", ""), "state"), good),
                (t.format("rover1", "event"), {"event": script, "goal_id": script, "reason": script * 10}),
                (t.format("rover1", "state"), json.dumps({**good, "mode": script, "planner_mode": script, "x_m": "X",
                                                          "goal": {"id": script, "x_m": 10.0, "y_m": 2.0}})
                 .replace('"X"', "1e400")),   # a number JSON allows that no float holds
                (t.format("rover2", "state"), {**good, "x_m": 1e300, "heading_deg": -1e300, "t_s": "soon"}),
            ]
            for where, payload in attacks:
                await mallory.send(where, payload)
            await _wait("the hostile strings shown as text", lambda: page.evaluate(
                "document.getElementById('events').textContent.includes('onerror')"), 15.0)
            await _wait("the hostile mode shown as text", lambda: page.evaluate(
                "(document.querySelector('.card[data-rover=rover1] .f-mode') || {}).textContent"
                "?.includes('<img src=x onerror')"), 15.0)
            frames = await page.evaluate("window.fleetMap.frames")
            # still live: a good state after the attack is drawn where it says
            await mallory.send(t.format("rover3", "state"), good)
            await _wait("rover3 drawn", lambda: page.evaluate("'rover3' in window.fleetMap.drawn"), 15.0)
            async def rover3_on_canvas() -> dict[str, Any] | None:
                d = (await page.evaluate(READ_DRAWN)).get("rover3")
                return d if d is not None and tuple(d["pixel"]) == _hex(d["colour"]) else None
            try:   # read after a frame of the page's own: a canvas the browser cleared must be drawn again
                d3 = await _wait("rover3's glyph on the canvas", rover3_on_canvas, 5.0)
            except AssertionError as exc:
                raise AssertionError(f"{exc}: {await page.evaluate(READ_DRAWN)}, canvas "
                                     f"{await page.evaluate(CANVAS_STATE)}") from None
            assert (d3["x_m"], d3["y_m"]) == (3.0, 4.0)
            assert await page.evaluate("window.fleetMap.frames") > frames
            assert await page.evaluate(f"typeof {PWNED}") == "undefined" and dialogs == []
            injected = await page.evaluate("document.querySelectorAll('#panel img, #panel script, #panel b, "
                                           "#attribution b, header img').length")
            assert injected == 0
            assert await page.locator("#attribution").text_content() == "<b>tiles</b> for the test"
            async def drops_shown() -> str | None:   # the server sends its drop counts twice a second
                text = await page.locator("#drops").text_content() or ""
                return text if "vehicle id 1" in text and "online" in text else None
            drops = await _wait("the drop counts shown", drops_shown, 10.0)
            assert "state: malformed JSON 4" in drops and "state: not UTF-8 1" in drops, drops
            r1 = next(r for r in await page.evaluate("window.fleetMap.rovers()") if r["id"] == "rover1")
            assert r1["s"]["x_m"] is None and r1["s"]["goal"]["id"] == script[:64]
            assert await page.evaluate("window.fleetMap.errors") == 0 and problems == []

            # the lat/lon view asks the operator's tile server for the tile under the rovers
            await page.click("#view-latlon")

            async def any_tiles() -> bool:
                return bool(tiles)
            await _wait("tiles asked for", any_tiles, 10.0)
            zoom = min(19, round((await page.evaluate("window.fleetMap.camera()"))["zoom"]))   # 19: --tiles-max-zoom
            want = _tile_of(good["lat_deg"], good["lon_deg"], zoom)
            asked = {tuple(int(v) for v in u.split("tiles.test/")[1].removesuffix(".png").split("/")) for u in tiles}
            assert (zoom, *want) in asked, (zoom, want, sorted(asked)[:5])
            assert "rover3" in await page.evaluate("window.fleetMap.drawn")
        finally:
            await browser.close()


def _png_1x1() -> bytes:
    """A 1x1 grey PNG (signature, IHDR, IDAT, IEND; RFC 2083), for the intercepted tile requests."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00\xb8\xb8\xb8")) + chunk(b"IEND", b""))


_PNG = _png_1x1()


def test_the_page_says_when_the_broker_goes_and_catches_up_when_it_returns(tmp_path: Path) -> None:
    passwd = make_passwd(tmp_path / "web.passwd", USER, PASSWORD)
    with run_broker(tmp_path, ("operator", "rover1")) as broker:
        web = start_web_map(broker, tmp_path, "--passwd", str(passwd))
        try:
            asyncio.run(_outage(broker, web.url))
        finally:
            code = web.stop()
        assert code == 0, web.log()[-2000:]


async def _outage(broker: Broker, url: str) -> None:
    from playwright.async_api import async_playwright

    state = {"t_s": 1.0, "x_m": 1.0, "y_m": 1.0, "heading_deg": 0.0, "mode": "HOLD", "planner_mode": "idle",
             "goal": None, "link_ok": True, "ready": True}
    async with async_playwright() as pw:
        browser = await launch_chromium(pw)
        try:
            page = await new_page(browser)
            await log_in(page, url, USER, PASSWORD)
            async with Operator(broker.login("rover1"), "rover1") as rover:
                await rover.send("rover-iba/rover1/state", state)
                await _wait("rover1 drawn", lambda: page.evaluate("'rover1' in window.fleetMap.drawn"), 15.0)
            broker.stop(hard=True)
            await _wait("the outage shown", lambda: page.evaluate(
                "document.getElementById('broker').textContent === 'broker DISCONNECTED'"), 15.0)
            broker.start()
            await _wait("the broker back", lambda: page.evaluate(
                "document.getElementById('broker').textContent === 'broker connected'"), 30.0)
            async with Operator(broker.login("rover1"), "rover1") as rover:
                await rover.send("rover-iba/rover1/state", {**state, "t_s": 2.0, "x_m": 5.0})
                await _wait("the new state drawn", lambda: page.evaluate(
                    "(window.fleetMap.drawn.rover1 || {}).x_m === 5"), 15.0)
            assert await page.evaluate("window.fleetMap.errors") == 0
        finally:
            await browser.close()
