"""``rover-iba-fleet``: every rover on the broker in one table, and goals and commands to any.

    rover-iba-fleet watch                       # live table: state, goal, last event, age
    rover-iba-fleet goal rover2 12.0,-4.5       # local NED metres (north, east)
    rover-iba-fleet goal rover2 -35.3627,149.1652 --latlon
    rover-iba-fleet command rover2 stop         # stop | resume | hold
    rover-iba-fleet web --passwd web.passwd     # the live map in a browser (docs/fleet-map.md)

The broker and the operator's login: ``--mqtt URL`` (or ``[mqtt] url`` of ``--config``), the
username and password from ``[mqtt]`` or ``$ROVER_IBA_MQTT_USERNAME`` /
``$ROVER_IBA_MQTT_PASSWORD`` (rover_iba/mqtt/connection.py). ``goal`` and ``command`` wait for the
rover's ack (``--ack-timeout``, 10 s): exit 0 accepted, 1 refused (the reason is printed), 3 no
ack (rover offline?);
with ``--wait S`` a goal also waits for ``reached`` (0) or ``unreachable``, ``pilot_override``
or a ``failsafe`` that dropped it (3). Exit 2: bad usage or config.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiomqtt

from rover_iba.cli_args import accept_negative_pairs, pair
from rover_iba.config import MqttSettings, RoverConfig, load_rover_config
from rover_iba.errors import ConfigError
from rover_iba.mqtt.connection import BrokerLogin, broker_login, make_client
from rover_iba.mqtt.operator import REQUEST_QOS, Request, command_request, goal_request, new_id
from rover_iba.mqtt.protocol import ROOT, VEHICLE_ID, Refusal, Topics, ends_goal

ACK_TIMEOUT_S = 10.0


@dataclass
class RoverView:
    vehicle_id: str
    online: bool | None = None
    state: dict[str, Any] = field(default_factory=dict)
    last_event: dict[str, Any] = field(default_factory=dict)
    heard_s: float = -math.inf    # when anything last came from it (the viewer's clock)
    state_s: float = -math.inf


class FleetView:
    """What the broker says about every rover, fed one message at a time. Pure."""

    def __init__(self) -> None:
        self.rovers: dict[str, RoverView] = {}
        self.malformed = 0

    def feed(self, topic: str, payload: bytes, now_s: float) -> RoverView | None:
        parts = topic.split("/")
        if len(parts) != 3 or parts[0] != ROOT or not VEHICLE_ID.match(parts[1]):
            return None
        vid, kind = parts[1], parts[2]
        if kind not in ("state", "event", "online", "ack"):
            return None
        try:
            value = json.loads(payload.decode("utf-8")) if payload else None
        except (UnicodeDecodeError, ValueError, RecursionError):  # RecursionError: runaway nesting
            self.malformed += 1
            return None
        view = self.rovers.setdefault(vid, RoverView(vid))
        if kind == "online":
            if not isinstance(value, bool):
                self.malformed += 1
                return view
            view.online = value
        elif kind == "state" and isinstance(value, dict):
            view.state, view.state_s = value, now_s
        elif kind == "event" and isinstance(value, dict):
            view.last_event = value
        elif kind != "ack":
            self.malformed += 1
            return view
        view.heard_s = now_s
        return view

    def render(self, now_s: float) -> str:
        head = ("rover", "online", "mode", "armed", "N m", "E m", "m/s", "planner", "goal", "last event", "link",
                "age s")
        rows = [head]
        for vid in sorted(self.rovers):
            r = self.rovers[vid]
            s = r.state
            goal = s.get("goal")
            goal_text = f"{goal.get('id')} ({_num(goal.get('x_m'), 1)},{_num(goal.get('y_m'), 1)})" \
                if isinstance(goal, dict) else "-"
            ev = r.last_event
            event_text = f"{ev.get('event')} {ev.get('goal_id') or ''}".strip() if ev else "-"
            rows.append((vid, {True: "yes", False: "NO", None: "?"}[r.online], str(s.get("mode", "?")),
                         "yes" if s.get("armed") else "no", _num(s.get("x_m"), 1), _num(s.get("y_m"), 1),
                         _num(s.get("speed_mps"), 2),
                         str(s.get("planner_mode", "?")) + (" (stopped)" if s.get("paused") else ""),
                         goal_text, event_text, "ok" if s.get("link_ok") else "LOST" if s else "?",
                         _num(now_s - r.state_s, 1) if math.isfinite(r.state_s) else "-"))
        widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
        return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in rows)


def _num(v: Any, digits: int) -> str:
    return f"{v:.{digits}f}" if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) else "-"


def _broker_options(p: argparse.ArgumentParser, default: Any) -> None:
    p.add_argument("--mqtt", metavar="URL", default=default,
                   help="broker (default: [mqtt] url of --config, else mqtt://127.0.0.1:1883)")
    p.add_argument("--config", type=Path, default=default,
                   help="a TOML file with an [mqtt] table (username, password_file, TLS)")
    p.add_argument("--mqtt-insecure", action="store_true", default=default or False,
                   help="allow a broker that is not on loopback without TLS")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rover-iba-fleet", description="Watch rover-iba rovers on an MQTT broker and "
                                "send them goals.")
    _broker_options(p, None)
    p.add_argument("--ack-timeout", type=float, default=ACK_TIMEOUT_S, metavar="S",
                   help=f"how long goal and command wait for the rover's ack (default {ACK_TIMEOUT_S:g} s)")
    # the broker options may also follow the command (rover-iba-fleet web --mqtt URL)
    after = argparse.ArgumentParser(add_help=False)
    _broker_options(after, argparse.SUPPRESS)
    sub = p.add_subparsers(dest="action", required=True)
    w = sub.add_parser("watch", parents=[after], help="a live table of every rover")
    w.add_argument("--for", dest="for_s", type=float, help="stop after this many seconds")
    w.add_argument("--every", type=float, default=1.0, help="redraw period in seconds (default 1)")
    g = accept_negative_pairs(sub.add_parser("goal", parents=[after], help="send a rover a goal"))
    g.add_argument("rover")
    g.add_argument("target", type=pair, metavar="N,E", help="north,east metres (or lat,lon with --latlon)")
    g.add_argument("--latlon", action="store_true")
    g.add_argument("--id", help="the goal's id (default: a fresh one)")
    g.add_argument("--wait", type=float, metavar="S", help="also wait up to S seconds for the outcome")
    c = sub.add_parser("command", parents=[after], help="send a rover stop, resume or hold")
    c.add_argument("rover")
    c.add_argument("command", choices=("stop", "resume", "hold"))
    try:
        from rover_iba.web.command import add_commands
    except ImportError:   # aiohttp missing: the map's commands say so when asked for
        for name in ("web", "passwd"):
            sub.add_parser(name, help="the fleet map (needs: pip install 'rover-iba[web]')")
    else:
        add_commands(sub, after)
    return p


def _login(args: argparse.Namespace) -> BrokerLogin:
    config = load_rover_config(args.config) if args.config else RoverConfig()
    settings: MqttSettings = config.mqtt
    url = args.mqtt or (None if settings.url else "mqtt://127.0.0.1:1883")
    return broker_login(settings, url, args.mqtt_insecure, config.source)


async def watch(login: BrokerLogin, for_s: float | None, every_s: float, out: Any = sys.stdout) -> FleetView:
    view = FleetView()
    tty = hasattr(out, "isatty") and out.isatty()
    async with make_client(login, f"rover-iba-fleet-{uuid.uuid4().hex[:8]}", max_queued_incoming=1000) as client:
        for kind in ("state", "event", "online"):
            await client.subscribe(f"{ROOT}/+/{kind}", qos=1)
        start = next_draw = time.monotonic()
        messages = client.messages.__aiter__()
        while for_s is None or time.monotonic() - start < for_s:
            try:
                m = await asyncio.wait_for(messages.__anext__(), max(0.01, next_draw - time.monotonic()))
                view.feed(m.topic.value, m.payload if isinstance(m.payload, bytes) else b"", time.monotonic())
            except TimeoutError:
                pass
            if time.monotonic() >= next_draw:
                table = view.render(time.monotonic())
                print(("\x1b[H\x1b[2J" if tty else "") + time.strftime("%H:%M:%S ") +
                      f"{len(view.rovers)} rover(s) on {login.address}\n{table}\n", file=out, flush=True)
                next_draw += every_s
    return view


async def request(login: BrokerLogin, req: Request, wait_s: float | None = None,
                  ack_timeout_s: float = ACK_TIMEOUT_S) -> tuple[int, str]:
    """Publish a goal or command and wait for its ack (and, with ``wait_s``, the goal's end)."""
    topics = Topics.for_vehicle(req.rover)
    async with make_client(login, f"rover-iba-fleet-{uuid.uuid4().hex[:8]}") as client:
        await client.subscribe(topics.ack, qos=1)
        await client.subscribe(topics.event, qos=1)
        await client.publish(req.topic, req.payload, qos=REQUEST_QOS)
        ack = await _first(client, topics.ack, lambda d: d.get("id") == req.id, ack_timeout_s)
        if ack is None:
            return 3, f"{req.rover}: no ack within {ack_timeout_s:g} s (is it online?)"
        if not ack.get("accepted"):
            return 1, f"{req.rover} refused {req.kind} {req.id}: {ack.get('reason')}"
        if wait_s is None:
            return 0, f"{req.rover} accepted {req.kind} {req.id}"
        end = await _first(client, topics.event, lambda d: d.get("goal_id") == req.id and ends_goal(d), wait_s)
        if end is None:
            return 3, f"{req.rover}: goal {req.id} not finished within {wait_s:g} s"
        return (0 if end["event"] == "reached" else 3), f"{req.rover}: goal {req.id} {end['event']}"


async def _first(client: aiomqtt.Client, topic: str, match: Any, timeout_s: float) -> dict[str, Any] | None:
    async def scan() -> dict[str, Any]:
        async for m in client.messages:
            if m.topic.value != topic or not isinstance(m.payload, bytes):
                continue
            try:
                doc = json.loads(m.payload)
            except (ValueError, RecursionError):
                continue
            if isinstance(doc, dict) and match(doc):
                return doc
        raise aiomqtt.MqttError("the message stream ended")
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except TimeoutError:
        return None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.action in ("web", "passwd"):
        try:
            from rover_iba.web.command import run_passwd
        except ImportError as exc:
            print(f"rover-iba-fleet {args.action}: the fleet map needs aiohttp: pip install 'rover-iba[web]' ({exc})",
                  file=sys.stderr)
            return 2
        if args.action == "passwd":
            return run_passwd(args)
    try:
        login = _login(args)
        if args.action in ("goal", "command") and not VEHICLE_ID.match(args.rover):
            raise ConfigError("rover", "vehicle id", f"expected 1-64 letters, digits, '-' or '_', got {args.rover!r}")
    except ConfigError as exc:
        print(f"rover-iba-fleet: {exc}", file=sys.stderr)
        return 2
    if args.action == "web":
        from rover_iba.web.command import run_web
        return run_web(args, login)
    try:
        if args.action == "watch":
            asyncio.run(watch(login, args.for_s, args.every))
            return 0
        req: Request | Refusal
        if args.action == "goal":
            gid = args.id or new_id("g")
            a, b = args.target
            req = (goal_request(args.rover, gid, lat_deg=a, lon_deg=b) if args.latlon
                   else goal_request(args.rover, gid, north_m=a, east_m=b))
        else:
            req = command_request(args.rover, new_id("c"), args.command)
        if isinstance(req, Refusal):
            print(f"rover-iba-fleet: {req.reason}", file=sys.stderr)
            return 2
        code, text = asyncio.run(request(login, req, args.wait if args.action == "goal" else None,
                                         args.ack_timeout))
    except aiomqtt.MqttError as exc:
        print(f"rover-iba-fleet: broker {login.address}: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        return 130
    print(text, file=sys.stderr if code else sys.stdout)
    return code


if __name__ == "__main__":
    sys.exit(main())
