"""``rover-iba-fleet web`` and ``rover-iba-fleet passwd``: the command-line side of the fleet map.

    rover-iba-fleet [--mqtt URL] [--config FILE] web [--listen 127.0.0.1:8080] [--passwd FILE]
        [--cert FILE --key FILE | --http-insecure] [--view-only] [--world W.toml]
        [--tiles URL-TEMPLATE [--tiles-attribution TEXT]] [--trail-minutes N]
    rover-iba-fleet passwd FILE USER      # the password from the terminal, or one line of stdin

Exit codes of ``web``: 0 after SIGINT or SIGTERM, 2 bad usage or config, 3 cannot listen.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import getpass
import logging
import os
import signal
import ssl
import sys
from pathlib import Path

from rover_iba.errors import ConfigError, WorldError
from rover_iba.mqtt.connection import BrokerLogin
from rover_iba.web.auth import PBKDF2_ITERATIONS, PasswordFile, access_rules, hash_password, valid_username
from rover_iba.web.hub import Hub
from rover_iba.web.layers import Tiles, tiles_from, world_layer
from rover_iba.web.server import MapServer, WebOptions, serve

DEFAULT_LISTEN = "127.0.0.1:8080"


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser], broker: argparse.ArgumentParser) -> None:
    """``web`` (with the broker options, which may follow it) and ``passwd``."""
    w = sub.add_parser("web", parents=[broker], help="serve the live fleet map (docs/fleet-map.md)")
    w.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                   help=f"address of the page (default {DEFAULT_LISTEN}; port 0 = any free one)")
    w.add_argument("--passwd", type=Path, metavar="FILE",
                   help="logins for the page (mosquitto_passwd format): required off loopback; without it "
                        "the map is a view, no goals or commands")
    w.add_argument("--cert", type=Path, help="HTTPS certificate (PEM)")
    w.add_argument("--key", type=Path, help="HTTPS private key (PEM)")
    w.add_argument("--http-insecure", action="store_true",
                   help="allow plain HTTP on an address other than loopback (logins in clear)")
    w.add_argument("--view-only", action="store_true", help="never offer goals or commands, even after login")
    w.add_argument("--world", type=Path, metavar="W.toml", help="a world file drawn under the rovers (SITL runs)")
    w.add_argument("--tiles", metavar="URL", help="map tiles for the lat/lon view: an http(s) template with "
                   "{z}/{x}/{y}, e.g. a tile server of your own")
    w.add_argument("--tiles-attribution", default="", metavar="TEXT", help="shown over the tiles")
    w.add_argument("--tiles-max-zoom", type=int, default=19, metavar="Z")
    w.add_argument("--trail-minutes", type=float, default=5.0, metavar="N",
                   help="how much of each rover's path is drawn (default 5)")
    p = sub.add_parser("passwd", help="add or change a login in a fleet map password file")
    p.add_argument("file", type=Path)
    p.add_argument("user")
    p.add_argument("--iterations", type=int, default=PBKDF2_ITERATIONS, help=argparse.SUPPRESS)


def parse_listen(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ConfigError("web --listen", text, "expected HOST:PORT, e.g. 127.0.0.1:8080")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        number = int(port)
    except ValueError:
        raise ConfigError("web --listen", text, "the port must be a number") from None
    if not 0 <= number <= 65535:
        raise ConfigError("web --listen", text, "the port must be 0..65535")
    return host, number


def _tls(args: argparse.Namespace) -> ssl.SSLContext | None:
    if bool(args.cert) != bool(args.key):
        raise ConfigError("web", "--cert", "HTTPS needs both --cert and --key")
    if not args.cert:
        return None
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    try:
        ctx.load_cert_chain(args.cert, args.key)
    except (OSError, ssl.SSLError) as exc:
        raise ConfigError("web", "--cert / --key", f"cannot use for HTTPS: {exc}") from None
    return ctx


def web_options(args: argparse.Namespace, broker: str) -> tuple[WebOptions, ssl.SSLContext | None]:
    """Everything ``web`` needs, checked before any I/O (ConfigError or WorldError otherwise)."""
    host, port = parse_listen(args.listen)
    tls = _tls(args)
    access = access_rules(host, None if args.passwd is None else str(args.passwd), tls is not None,
                          args.http_insecure, args.view_only)
    passwords = PasswordFile.load(args.passwd) if args.passwd else None
    world = None
    if args.world:
        from rover_iba.world import load_world
        world = world_layer(load_world(args.world))
    tiles: Tiles | None = tiles_from(args.tiles, args.tiles_attribution, args.tiles_max_zoom) if args.tiles else None
    if not 0.1 <= args.trail_minutes <= 24 * 60:
        raise ConfigError("web", "--trail-minutes", "expected 0.1..1440")
    return WebOptions(host, port, access, passwords, tiles, world, args.trail_minutes * 60.0, broker), tls


def run_web(args: argparse.Namespace, login: BrokerLogin) -> int:
    try:
        options, tls = web_options(args, str(login.address))
    except (ConfigError, WorldError) as exc:
        print(f"rover-iba-fleet: {exc}", file=sys.stderr)   # the source names the command or the file
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        return asyncio.run(_main(options, login, tls))
    except KeyboardInterrupt:
        return 0


async def _main(options: WebOptions, login: BrokerLogin, tls: ssl.SSLContext | None) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    server = MapServer(options, publisher=_Offline())
    hub = Hub(login, server.model, server.deliver, server.on_ack, server.on_broker)
    server.publisher = hub

    def started(url: str) -> None:
        mode = ("login required" if options.access.login_required else "view only: no login, no control")
        print(f"rover-iba-fleet web: {url} ({mode}; broker {login.address})", flush=True)

    async def http() -> None:
        try:
            await serve(server, tls, stop, started)
        finally:
            stop.set()

    failed: list[BaseException] = []
    try:
        async with asyncio.TaskGroup() as tasks:
            tasks.create_task(http(), name="http")
            tasks.create_task(hub.run(stop), name="mqtt")
            tasks.create_task(server.ticker(stop), name="ticker")
    except* OSError as group:
        failed.extend(group.exceptions)
    if failed:
        print(f"rover-iba-fleet web: cannot listen on {options.host}:{options.port}: {failed[0]}", file=sys.stderr)
        return 3
    return 0


class _Offline:
    connected = False

    async def publish(self, request: object) -> None:
        raise ConnectionError("not connected to the broker yet")


def run_passwd(args: argparse.Namespace) -> int:
    """Add or replace USER's line in FILE (created with mode 600)."""
    if not valid_username(args.user):
        print("rover-iba-fleet passwd: a user name is 1-64 printable characters without ':'", file=sys.stderr)
        return 2
    if sys.stdin.isatty():
        password = getpass.getpass(f"password for {args.user}: ")
        if getpass.getpass("again: ") != password:
            print("rover-iba-fleet passwd: the two passwords differ", file=sys.stderr)
            return 2
    else:
        password = sys.stdin.readline().rstrip("\r\n")
    if len(password) < 8:
        print("rover-iba-fleet passwd: use at least 8 characters", file=sys.stderr)
        return 2
    path: Path = args.file
    lines = []
    with contextlib.suppress(FileNotFoundError):
        lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.partition(":")[0] != args.user]
    lines.append(f"{args.user}:{hash_password(password, args.iterations)}")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        out.write("\n".join(lines) + "\n")
    print(f"rover-iba-fleet passwd: {args.user} written to {path}")
    return 0
