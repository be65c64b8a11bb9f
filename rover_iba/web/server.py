"""``rover-iba-fleet web``: the fleet map's HTTP and WebSocket server (aiohttp).

Routes: ``/`` the page, ``/static/*`` its script and style (package data, read once), ``/ws``
the live feed, ``/login`` and ``/logout`` when a password file is given. Every response carries
a Content-Security-Policy that allows scripts, styles and connections only from this server and
images only from here and the operator's tile origin, so even a string that slipped through
both the sanitizer and the page's text-only rendering could not run. The Host header must name
this server (on loopback: no DNS rebinding), and the WebSocket and the login form take requests
only from this server's own page (the Origin header), so a page on another site cannot use an
operator's session.

The feed (server to page), one JSON object per WebSocket message::

    {"type": "hello", "user", "control", "login", "broker", "tiles", "world", "trail_s", "fleet", "drops", "now"}
    {"type": "batch", "now": <server unix s>, "items": [{"k": "state" | "scan" | "event" | "online" |
                                                          "status" | "drops" | "broker", ...}, ...]}
    {"type": "reply", "req", "state": "sent" | "accepted" | "refused" | "timeout" | "error", "reason", ...}

Each page has an :class:`~rover_iba.web.outbox.Outbox`: the latest state, scan and flags of a
rover replace unsent ones, and batches go out at most every BATCH_GAP_S, so a slow page costs
memory bounded by the fleet, not by time.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.resources
import itertools
import json
import logging
import ssl
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import aiohttp
from aiohttp import web

from rover_iba.mqtt.operator import Request
from rover_iba.web.auth import (
    Access,
    LoginLimiter,
    PasswordFile,
    Sessions,
    host_allowed,
    origin_allowed,
    valid_username,
)
from rover_iba.web.control import Control, reply
from rover_iba.web.layers import Tiles
from rover_iba.web.model import AckHeard, FleetModel, to_json
from rover_iba.web.outbox import Outbox

log = logging.getLogger("rover_iba.web")
COOKIE = "rover_iba_session"
BATCH_GAP_S = 0.05          # at most 20 batches a second to a page
TICK_S = 0.5                # ack timeouts, time-driven status changes, drop counts
MAX_PAGES = 50
SESSION_ENDED = 4401          # WebSocket close code: the page's login session is over
MAX_FORM_BYTES = 4096
WS_MAX_MESSAGE_BYTES = 64 * 1024   # beyond: closed with 1009; beyond 1024: refused with a reply
STATIC = {"index.html": "text/html", "login.html": "text/html", "map.js": "text/javascript",
          "map.css": "text/css"}


class Publisher(Protocol):
    """Where requests go (the :class:`~rover_iba.web.hub.Hub`; a list in tests)."""

    connected: bool

    async def publish(self, request: Request) -> None: ...


@dataclass(frozen=True)
class WebOptions:
    host: str
    port: int
    access: Access
    passwords: PasswordFile | None = None
    tiles: Tiles | None = None
    world: dict[str, Any] | None = None
    trail_s: float = 300.0
    broker: str = ""


@dataclass(eq=False)
class Page:
    id: str
    user: str | None
    control: bool
    ws: web.WebSocketResponse
    token: str | None = None      # the login session it was opened with
    outbox: Outbox = field(default_factory=Outbox)
    wake: asyncio.Event = field(default_factory=asyncio.Event)


def _static_files() -> dict[str, bytes]:
    folder = importlib.resources.files("rover_iba.web") / "static"
    return {name: (folder / name).read_bytes() for name in STATIC}


class MapServer:
    def __init__(self, options: WebOptions, publisher: Publisher,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.options = options
        self.publisher = publisher
        self.clock = clock
        self.model = FleetModel(options.trail_s)
        self.control = Control()
        self.sessions = Sessions()
        self.logins = LoginLimiter()
        self.pages: dict[str, Page] = {}
        self.counts: Counter[str] = Counter()
        self.static = _static_files()
        self._page_ids = itertools.count(1)
        self._last_drops: dict[str, int] = {}
        img = "'self' data:" + (f" {options.tiles.origin}" if options.tiles else "")
        self.csp = ("default-src 'none'; script-src 'self'; style-src 'self'; connect-src 'self'; "
                    f"img-src {img}; form-action 'self'; frame-ancestors 'none'; base-uri 'none'")

    # --- the broker's side (called by the Hub) ----------------------------------------------

    def deliver(self, updates: list[dict[str, Any]]) -> None:
        """Updates from the model to every page: each serialised once."""
        for update in updates:
            item = to_json(update)
            for page in self.pages.values():
                page.outbox.put(update["k"], str(update.get("id", "")), item)
                page.wake.set()

    def on_ack(self, heard: AckHeard) -> None:
        answer = self.control.acked(heard.rover, heard.ack)
        if answer is not None:
            self._reply(*answer)

    def on_broker(self, connected: bool) -> None:
        self.deliver([{"k": "broker", "connected": connected}])

    def _reply(self, page_id: str, doc: dict[str, Any]) -> None:
        page = self.pages.get(page_id)
        if page is not None:
            page.outbox.put("reply", "", to_json(doc))
            page.wake.set()

    def tick(self) -> None:
        """Ack timeouts, labels that change with time, and new drop counts."""
        for page_id, doc in self.control.expire(self.clock()):
            self._reply(page_id, doc)
        updates = self.model.refresh(time.time())
        drops = self.model.drops()
        if drops != self._last_drops:
            self._last_drops = drops
            updates.append({"k": "drops", "counts": drops})
        if updates:
            self.deliver(updates)

    async def ticker(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            self.tick()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), TICK_S)

    # --- HTTP -----------------------------------------------------------------------------------

    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._guard], client_max_size=MAX_FORM_BYTES)
        app.router.add_get("/", self._index)
        app.router.add_get("/login", self._login_page)
        app.router.add_post("/login", self._login)
        app.router.add_post("/logout", self._logout)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/favicon.ico", self._no_icon)
        return app

    @web.middleware
    async def _guard(self, request: web.Request,
                     handler: Callable[[web.Request], Awaitable[web.StreamResponse]]) -> web.StreamResponse:
        if not host_allowed(request.headers.get("Host"), self.options.host, self.options.port):
            self.counts["bad host"] += 1
            return web.Response(status=421, text="this server does not answer to that host name\n")
        try:
            response = await handler(request)
        except web.HTTPException as exc:   # redirects and refusals carry the headers too
            self._secure(exc.headers)
            raise
        self._secure(response.headers)
        return response

    def _secure(self, h: Any) -> None:
        h.setdefault("Content-Security-Policy", self.csp)
        h.setdefault("X-Content-Type-Options", "nosniff")
        h.setdefault("X-Frame-Options", "DENY")
        h.setdefault("Referrer-Policy", "same-origin")   # "no-referrer" would make the login's Origin "null"
        h.setdefault("Cache-Control", "no-store")
        h.setdefault("Cross-Origin-Opener-Policy", "same-origin")
        h.setdefault("Cross-Origin-Resource-Policy", "same-origin")

    def user_of(self, request: web.Request) -> str | None:
        return self.sessions.user(request.cookies.get(COOKIE), self.clock())

    def _file(self, name: str) -> web.Response:
        return web.Response(body=self.static[name], content_type=STATIC[name], charset="utf-8")

    async def _index(self, request: web.Request) -> web.StreamResponse:
        if not self.options.access.may_view(self.user_of(request)):
            raise web.HTTPSeeOther("/login")
        return self._file("index.html")

    async def _no_icon(self, request: web.Request) -> web.StreamResponse:
        return web.Response(status=204)

    async def _static(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        if name not in STATIC or name.endswith(".html"):
            raise web.HTTPNotFound()
        return self._file(name)

    async def _login_page(self, request: web.Request) -> web.StreamResponse:
        if not self.options.access.login_required:
            raise web.HTTPSeeOther("/")
        return self._file("login.html")

    async def _login(self, request: web.Request) -> web.StreamResponse:
        passwords = self.options.passwords
        if passwords is None:
            raise web.HTTPNotFound()
        if not origin_allowed(request.headers.get("Origin"), request.headers.get("Host"), self.options.access.tls):
            self.counts["login: bad origin"] += 1
            raise web.HTTPForbidden(text="login only from this server's own page\n")
        address = request.remote or "?"
        if not self.logins.allow(address, self.clock()):
            self.counts["login: rate limited"] += 1
            raise web.HTTPTooManyRequests(text="too many login attempts: wait a few seconds\n",
                                          headers={"Retry-After": "5"})
        try:
            form = await request.post()
        except (ValueError, web.HTTPRequestEntityTooLarge):
            raise web.HTTPBadRequest(text="bad login form\n") from None
        user, password = form.get("user"), form.get("password")
        if not isinstance(user, str) or not isinstance(password, str) or not valid_username(user) \
                or len(password) > 1024:
            self.counts["login: refused"] += 1
            raise web.HTTPSeeOther("/login?failed=1")
        ok = await asyncio.to_thread(passwords.verify, user, password)
        if not ok:
            self.counts["login: refused"] += 1
            log.warning("fleet map: login refused for %r from %s", user[:64], address)
            raise web.HTTPSeeOther("/login?failed=1")
        self.counts["login: ok"] += 1
        log.info("fleet map: %r logged in from %s", user, address)
        response = web.HTTPSeeOther("/")
        response.set_cookie(COOKIE, self.sessions.create(user, self.clock()), httponly=True, samesite="Strict",
                            secure=self.options.access.tls, path="/")
        raise response

    async def _logout(self, request: web.Request) -> web.StreamResponse:
        if not origin_allowed(request.headers.get("Origin"), request.headers.get("Host"), self.options.access.tls):
            raise web.HTTPForbidden(text="logout only from this server's own page\n")
        self.sessions.end(request.cookies.get(COOKIE))
        response = web.HTTPSeeOther("/login" if self.options.access.login_required else "/")
        response.del_cookie(COOKIE, path="/")
        raise response

    # --- the WebSocket ------------------------------------------------------------------------

    def hello(self, page: Page) -> str:
        o = self.options
        return to_json({"type": "hello", "user": page.user, "control": page.control,
                        "login": o.access.login_required,
                        "broker": {"address": o.broker, "connected": self.publisher.connected},
                        "tiles": None if o.tiles is None else o.tiles.layer(), "world": o.world,
                        "trail_s": o.trail_s, "fleet": self.model.snapshot(), "drops": self.model.drops(),
                        "now": time.time()})

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not origin_allowed(request.headers.get("Origin"), request.headers.get("Host"), self.options.access.tls):
            self.counts["ws: bad origin"] += 1
            raise web.HTTPForbidden(text="the feed is only for this server's own page\n")
        user = self.user_of(request)
        if not self.options.access.may_view(user):
            self.counts["ws: no login"] += 1
            raise web.HTTPUnauthorized(text="log in first\n")
        if len(self.pages) >= MAX_PAGES:
            raise web.HTTPServiceUnavailable(text=f"{MAX_PAGES} pages are open already\n")
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=WS_MAX_MESSAGE_BYTES)
        await ws.prepare(request)
        page = Page(f"page-{next(self._page_ids)}", user, self.options.access.may_control(user), ws,
                    request.cookies.get(COOKIE))
        hello = self.hello(page)
        self.pages[page.id] = page   # before the await: what arrives while the hello goes out queues behind it
        sender: asyncio.Task[None] | None = None
        try:
            await ws.send_str(hello)
            sender = asyncio.create_task(self._send(page), name=f"send-{page.id}")
            async for message in ws:
                if message.type is aiohttp.WSMsgType.TEXT:
                    await self._from_page(page, message.data)
                elif message.type is aiohttp.WSMsgType.BINARY:
                    self.counts["ws: refused"] += 1
                    self._reply(page.id, reply(None, "error", "binary messages are not understood"))
                elif message.type is aiohttp.WSMsgType.ERROR:
                    break
        finally:
            self.pages.pop(page.id, None)
            self.control.forget(page.id)
            if sender is not None:
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await sender
        return ws

    async def _from_page(self, page: Page, data: str) -> None:
        self.counts["ws: messages"] += 1
        if not page.control:
            self.counts["ws: refused"] += 1
            why = ("this map is view-only" if self.options.access.login_required
                   else "log in to steer: start the server with --passwd")
            req = _req_of(data)
            self._reply(page.id, reply(req, "error", why))
            return
        if self.options.access.login_required and self.sessions.user(page.token, self.clock()) is None:
            self.counts["ws: session ended"] += 1   # logged out elsewhere, or idle too long: log in again
            await page.ws.close(code=SESSION_ENDED, message=b"the login session ended")
            return
        request, answer = self.control.request(page.id, data, self.clock())
        self._reply(page.id, answer)
        if request is None:
            self.counts["ws: refused"] += 1
            return
        log.info("fleet map: %s sends %s %s to %s", page.user, request.kind, request.doc, request.rover)
        try:
            await self.publisher.publish(request)
        except Exception as exc:   # NotConnected, aiomqtt.MqttError, a timeout: the page is told
            failed = self.control.failed(request, f"not sent: {exc}")
            if failed is not None:
                self._reply(*failed)

    async def _send(self, page: Page) -> None:
        try:
            while True:
                await page.wake.wait()
                page.wake.clear()
                items, resync = page.outbox.take()
                if resync:
                    self.counts["ws: resyncs"] += 1
                    await page.ws.send_str(self.hello(page))
                elif items:
                    await page.ws.send_str(f'{{"type":"batch","now":{time.time():.3f},"items":[{",".join(items)}]}}')
                await asyncio.sleep(BATCH_GAP_S)
        except (ConnectionResetError, RuntimeError):   # the page went away mid-send
            return


def _req_of(data: str) -> int | None:
    with contextlib.suppress(ValueError, AttributeError, RecursionError):
        req = json.loads(data[:1024]).get("req")
        if isinstance(req, int) and not isinstance(req, bool) and 0 <= req < 2**31:
            return req
    return None


async def serve(server: MapServer, ssl_context: ssl.SSLContext | None, stop: asyncio.Event,
                started: Callable[[str], None]) -> None:
    """Listen until ``stop``; ``started`` gets the page's URL (with the real port when it was 0)."""
    runner = web.AppRunner(server.app(), access_log=None, handle_signals=False)
    await runner.setup()
    try:
        site = web.TCPSite(runner, server.options.host, server.options.port, ssl_context=ssl_context)
        await site.start()
        host, port = runner.addresses[0][:2]
        if server.options.port == 0:
            server.options = _with_port(server.options, int(port))
        shown = f"[{host}]" if ":" in str(host) else str(host)
        started(f"{'https' if ssl_context else 'http'}://{shown}:{port}/")
        await stop.wait()
    finally:
        for page in list(server.pages.values()):
            with contextlib.suppress(Exception):
                await page.ws.close(code=aiohttp.WSCloseCode.GOING_AWAY, message=b"server shutting down")
        await runner.cleanup()


def _with_port(options: WebOptions, port: int) -> WebOptions:
    return replace(options, port=port)
