"""The fleet map server's rules, through real HTTP and WebSocket requests on loopback
(aiohttp's test server) with a recording stand-in for the broker: who may see, who may steer,
the password file, sessions, Host and Origin checks, headers, and hostile page messages."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import shutil
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from aiohttp.test_utils import TestClient, TestServer

from rover_iba.errors import ConfigError
from rover_iba.mqtt.operator import Request
from rover_iba.web.auth import (
    LOGIN_BURST,
    Access,
    LoginLimiter,
    PasswordFile,
    Sessions,
    access_rules,
    check_password,
    hash_password,
    host_allowed,
    origin_allowed,
)
from rover_iba.web.layers import tiles_from
from rover_iba.web.server import COOKIE, MapServer, WebOptions
from sitl.ports import free_tcp_port
from tests.conftest import ROOT

PASSWORD = "correct horse battery"


class Recorder:
    """Stands in for the broker connection: keeps what would have been published."""

    def __init__(self) -> None:
        self.connected = True
        self.sent: list[Request] = []

    async def publish(self, request: Request) -> None:
        self.sent.append(request)


def passwd_file(tmp_path: Path, user: str = "alice") -> PasswordFile:
    path = tmp_path / "web.passwd"
    path.write_text(f"# fleet map logins\n\n{user}:{hash_password(PASSWORD, iterations=1000)}\n")
    return PasswordFile.load(path)


@contextlib.asynccontextmanager
async def running(tmp_path: Path, login: bool, view_only: bool = False,
                  tiles: str | None = None) -> AsyncIterator[tuple[TestClient[Any, Any], MapServer, Recorder]]:
    port = free_tcp_port()
    access = access_rules("127.0.0.1", "x" if login else None, False, False, view_only)
    options = WebOptions("127.0.0.1", port, access, passwd_file(tmp_path) if login else None,
                         tiles_from(tiles) if tiles else None, broker="mqtt://127.0.0.1:1883")
    broker = Recorder()
    server = MapServer(options, broker)
    client = TestClient(TestServer(server.app(), host="127.0.0.1", port=port))
    await client.start_server()
    try:
        yield client, server, broker
    finally:
        await client.close()


def origin(client: TestClient[Any, Any]) -> dict[str, str]:
    return {"Origin": f"http://127.0.0.1:{client.port}"}


async def log_in(client: TestClient[Any, Any], password: str = PASSWORD) -> aiohttp.ClientResponse:
    return await client.post("/login", data={"user": "alice", "password": password}, headers=origin(client),
                             allow_redirects=False)


async def next_json(ws: aiohttp.ClientWebSocketResponse, kind: str, timeout_s: float = 10.0) -> dict[str, Any]:
    """The next message of a type (a reply may come alone or inside a batch)."""
    async with asyncio.timeout(timeout_s):
        while True:
            msg = json.loads((await ws.receive()).data)
            if msg["type"] == kind:
                return dict(msg)
            if kind == "reply" and msg["type"] == "batch":
                for item in msg["items"]:
                    if item.get("type") == "reply":
                        return dict(item)


# --- the rules at start-up ---------------------------------------------------------------------------

def test_off_loopback_a_login_and_tls_are_required() -> None:
    assert access_rules("127.0.0.1", None, False, False, False) == Access(False, False, False)
    assert access_rules("::1", "f", False, False, False) == Access(True, True, False)
    assert access_rules("localhost", "f", False, False, True) == Access(True, False, False)
    with pytest.raises(ConfigError, match="--passwd"):
        access_rules("0.0.0.0", None, True, True, False)
    with pytest.raises(ConfigError, match="--passwd"):
        access_rules("192.168.1.20", None, False, True, False)
    with pytest.raises(ConfigError, match="--cert and --key"):
        access_rules("0.0.0.0", "f", False, False, False)
    assert access_rules("0.0.0.0", "f", True, False, False).control
    assert access_rules("0.0.0.0", "f", False, True, False).login_required


def test_the_command_refuses_an_open_address_without_a_login() -> None:
    r = subprocess.run([sys.executable, "-m", "rover_iba.fleet", "web", "--listen", "0.0.0.0:0"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--passwd" in r.stderr, r.stderr


def test_tile_templates_are_checked() -> None:
    t = tiles_from("https://tiles.example.org/{z}/{x}/{y}.png", "© the tile makers")
    assert t.origin == "https://tiles.example.org" and t.layer()["attribution"] == "© the tile makers"
    for bad in ("ftp://x/{z}/{x}/{y}", "https://x/{z}/{x}.png", "https://x/{z}/{x}/{y}/{s}",
                "https://x/{z}/{x}/{y}\"onerror=", "https://u:p@x/{z}/{x}/{y}", "/tiles/{z}/{x}/{y}"):
        with pytest.raises(ConfigError):
            tiles_from(bad)


# --- the password file ------------------------------------------------------------------------------

@pytest.mark.skipif(shutil.which("mosquitto_passwd") is None, reason="needs mosquitto_passwd (apt install mosquitto)")
@pytest.mark.parametrize("scheme", ["sha512-pbkdf2", "sha512"])
def test_a_file_written_by_mosquitto_passwd_is_read(tmp_path: Path, scheme: str) -> None:
    path = tmp_path / "m.passwd"
    subprocess.run(["mosquitto_passwd", "-H", scheme, "-c", "-b", str(path), "bob", "pw with spaces"], check=True,
                   capture_output=True)
    pf = PasswordFile.load(path)
    assert pf.entries["bob"].startswith("$7$" if scheme == "sha512-pbkdf2" else "$6$")
    assert pf.verify("bob", "pw with spaces")
    assert not pf.verify("bob", "pw with spaces ") and not pf.verify("eve", "pw with spaces")


def test_hashes_round_trip_and_malformed_entries_never_match(tmp_path: Path) -> None:
    entry = hash_password("s3cret", iterations=2000, salt=b"0123456789ab")
    _, v, it, salt, digest = entry.split("$")
    assert (v, it, base64.b64decode(salt), len(base64.b64decode(digest))) == ("7", "2000", b"0123456789ab", 64)
    assert check_password("s3cret", entry) and not check_password("s3cret!", entry)
    for bad in ("", "$7$", "$7$x$AA==$AA==", "$7$0$AA==$AA==", "$7$99999999999$AA==$AA==", "$7$10$!!$AA==",
                "$5$abc", "plain"):
        assert not check_password("s3cret", bad)
    (tmp_path / "bad").write_text("alice:plaintext\n")
    with pytest.raises(ConfigError, match=r"bad:1"):
        PasswordFile.load(tmp_path / "bad")
    (tmp_path / "empty").write_text("# nobody\n")
    with pytest.raises(ConfigError, match="no users"):
        PasswordFile.load(tmp_path / "empty")


def test_the_passwd_command_writes_a_file_the_server_reads(tmp_path: Path) -> None:
    path = tmp_path / "web.passwd"
    for user, pw in (("alice", "first password"), ("bob", "second password"), ("alice", "changed password")):
        r = subprocess.run([sys.executable, "-m", "rover_iba.fleet", "passwd", str(path), user, "--iterations", "1000"],
                           cwd=ROOT, input=pw + "\n", capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
    assert path.stat().st_mode & 0o777 == 0o600
    pf = PasswordFile.load(path)
    assert sorted(pf.entries) == ["alice", "bob"]
    assert pf.verify("alice", "changed password") and not pf.verify("alice", "first password")
    short = subprocess.run([sys.executable, "-m", "rover_iba.fleet", "passwd", str(path), "carol"], cwd=ROOT,
                           input="short\n", capture_output=True, text=True, timeout=60)
    assert short.returncode == 2


# --- sessions, login tries, Host and Origin ---------------------------------------------------------------

def test_sessions_expire_when_idle_and_are_bounded() -> None:
    s = Sessions(idle_s=10.0, max_sessions=3)
    t = s.create("alice", 0.0)
    assert s.user(t, 9.0) == "alice" and s.user(t, 18.0) == "alice", "use refreshes it"
    assert s.user(t, 28.5) is None and s.user(t, 29.0) is None
    tokens = [s.create(f"u{i}", 30.0) for i in range(4)]
    assert s.user(tokens[0], 30.0) is None and s.user(tokens[3], 30.0) == "u3"
    assert len(tokens[3]) >= 40 and s.user("guess", 30.0) is None and s.user(None, 30.0) is None
    s.end(tokens[3])
    assert s.user(tokens[3], 30.0) is None


def test_login_tries_are_limited_per_address() -> None:
    lim = LoginLimiter(burst=3, per_s=0.5)
    assert [lim.allow("a", 0.0) for _ in range(4)] == [True, True, True, False]
    assert lim.allow("b", 0.0), "another address has its own"
    assert not lim.allow("a", 1.0) and lim.allow("a", 2.1)


def test_host_and_origin() -> None:
    assert host_allowed("127.0.0.1:8080", "127.0.0.1", 8080) and host_allowed("localhost:8080", "127.0.0.1", 8080)
    assert not host_allowed("evil.example:8080", "127.0.0.1", 8080), "DNS rebinding"
    assert not host_allowed("127.0.0.1:9999", "127.0.0.1", 8080) and not host_allowed(None, "127.0.0.1", 8080)
    assert host_allowed("rover-base.lan:8443", "0.0.0.0", 8443)
    assert origin_allowed("http://127.0.0.1:8080", "127.0.0.1:8080", False)
    assert not origin_allowed("http://evil.example", "127.0.0.1:8080", False)
    assert not origin_allowed("null", "127.0.0.1:8080", False) and not origin_allowed(None, "127.0.0.1:8080", False)
    assert not origin_allowed("http://127.0.0.1:8080", "127.0.0.1:8080", True), "https page, http origin"


# --- through HTTP and the WebSocket ---------------------------------------------------------------------

@pytest.mark.asyncio
async def test_without_a_password_file_the_page_is_a_view_and_takes_no_goal(tmp_path: Path) -> None:
    async with running(tmp_path, login=False) as (client, _, broker):
        page = await client.get("/")
        assert page.status == 200 and "rover-iba fleet map" in await page.text()
        assert (await client.get("/login", allow_redirects=False)).status == 303
        async with client.ws_connect("/ws", headers=origin(client)) as ws:
            hello = await next_json(ws, "hello")
            assert hello["control"] is False and hello["login"] is False and hello["user"] is None
            await ws.send_str(json.dumps({"type": "goal", "req": 1, "rover": "rover1", "x_m": 1.0, "y_m": 2.0}))
            answer = await next_json(ws, "reply")
            assert answer["state"] == "error" and "log in to steer" in answer["reason"] and answer["req"] == 1
        assert broker.sent == []


@pytest.mark.asyncio
async def test_with_a_password_file_everything_needs_a_login_and_the_login_can_steer(tmp_path: Path) -> None:
    async with running(tmp_path, login=True) as (client, server, broker):
        r = await client.get("/", allow_redirects=False)
        assert r.status == 303 and r.headers["Location"] == "/login"
        assert "Content-Security-Policy" in r.headers, "refusals carry the headers too"
        assert (await client.get("/login")).status == 200
        with pytest.raises(aiohttp.WSServerHandshakeError) as no_login:
            await client.ws_connect("/ws", headers=origin(client))
        assert no_login.value.status == 401
        # a login from another site's page, or without an Origin: refused before the password is looked at
        for headers in ({"Origin": "http://evil.example"}, {}):
            r = await client.post("/login", data={"user": "alice", "password": PASSWORD}, headers=headers,
                                  allow_redirects=False)
            assert r.status == 403 and COOKIE not in r.cookies
        wrong = await log_in(client, "guess")
        assert wrong.status == 303 and wrong.headers["Location"] == "/login?failed=1" and COOKIE not in wrong.cookies
        ok = await log_in(client)
        assert ok.status == 303 and ok.headers["Location"] == "/"
        cookie = ok.headers["Set-Cookie"]
        assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Path=/" in cookie
        assert PASSWORD not in cookie and "alice" not in cookie
        assert (await client.get("/", allow_redirects=False)).status == 200
        async with client.ws_connect("/ws", headers=origin(client)) as ws:
            hello = await next_json(ws, "hello")
            assert hello["control"] is True and hello["user"] == "alice"
            assert "password" not in json.dumps(hello)
            await ws.send_str(json.dumps({"type": "goal", "req": 7, "rover": "rover1", "x_m": 12.0, "y_m": -4.5}))
            sent = await next_json(ws, "reply")
            assert sent["state"] == "sent" and sent["req"] == 7
            (req,) = broker.sent
            assert req.topic == "rover-iba/rover1/goal" and json.loads(req.payload) == {"id": sent["id"], "x_m": 12.0,
                                                                                      "y_m": -4.5}
            # the rover's ack, through the model as it would come from the broker
            server.on_ack(server.model.feed("rover-iba/rover1/ack", json.dumps(
                {"id": sent["id"], "accepted": False, "reason": "outside the geofence: 13 m"}).encode(), 0.0))  # type: ignore[arg-type]
            done = await next_json(ws, "reply")
            assert (done["state"], done["reason"], done["req"]) == ("refused", "outside the geofence: 13 m", 7)
            # a page on another site cannot open the feed with this session's cookie
            with pytest.raises(aiohttp.WSServerHandshakeError) as cross:
                await client.ws_connect("/ws", headers={"Origin": "http://evil.example"})
            assert cross.value.status == 403
            # logged out in another tab: this page's next request is not sent, and the feed closes
            r = await client.post("/logout", headers=origin(client), allow_redirects=False)
            assert r.status == 303
            await ws.send_str(json.dumps({"type": "command", "req": 8, "rover": "rover1", "command": "stop"}))
            closing = await ws.receive()
            assert closing.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED) and ws.close_code == 4401
            assert len(broker.sent) == 1
        # the session is gone for good
        client.session.cookie_jar.clear()
        assert (await client.get("/", allow_redirects=False)).status == 303


@pytest.mark.asyncio
async def test_a_view_only_server_never_offers_control_even_after_login(tmp_path: Path) -> None:
    async with running(tmp_path, login=True, view_only=True) as (client, _, broker):
        await log_in(client)
        async with client.ws_connect("/ws", headers=origin(client)) as ws:
            assert (await next_json(ws, "hello"))["control"] is False
            await ws.send_str(json.dumps({"type": "command", "req": 2, "rover": "rover1", "command": "stop"}))
            assert "view-only" in (await next_json(ws, "reply"))["reason"]
        assert broker.sent == []


@pytest.mark.asyncio
async def test_logins_are_rate_limited(tmp_path: Path) -> None:
    async with running(tmp_path, login=True) as (client, _, _):
        codes = [(await log_in(client, "guess")).status for _ in range(LOGIN_BURST + 2)]
        assert codes == [303] * LOGIN_BURST + [429, 429]
        assert (await log_in(client)).status == 429, "even the right password waits"


@pytest.mark.asyncio
async def test_headers_host_check_and_static_files(tmp_path: Path) -> None:
    async with running(tmp_path, login=False, tiles="https://tiles.example.org/{z}/{x}/{y}.png") as (client, _, _):
        r = await client.get("/")
        csp = r.headers["Content-Security-Policy"]
        assert "script-src 'self'" in csp and "default-src 'none'" in csp
        assert "img-src 'self' data: https://tiles.example.org" in csp and "frame-ancestors 'none'" in csp
        assert r.headers["X-Content-Type-Options"] == "nosniff" and r.headers["X-Frame-Options"] == "DENY"
        js = await client.get("/static/map.js")
        assert js.status == 200 and js.content_type == "text/javascript"
        assert "innerHTML" not in await js.text(), "the page never parses data as HTML"
        for missing in ("/static/../auth.py", "/static/index.html", "/static/nope.js"):
            assert (await client.get(missing)).status == 404
        r = await client.get("/", headers={"Host": f"evil.example:{client.port}"})
        assert r.status == 421


@pytest.mark.asyncio
async def test_hostile_page_messages_get_errors_and_the_connection_lives(tmp_path: Path) -> None:
    async with running(tmp_path, login=True) as (client, server, broker):
        await log_in(client)
        async with client.ws_connect("/ws", headers=origin(client)) as ws:
            await next_json(ws, "hello")
            hostile = ["{", "null", "[]", '{"type": "goal"}', '{"type": "goal", "req": 1, "rover": "rover1", '
                       '"x_m": NaN, "y_m": 0}', json.dumps({"type": "goal", "req": 2, "rover": "<img src=x>",
                                                            "x_m": 1, "y_m": 1}), "x" * 5000, "\x00\xff"]
            for text in hostile:
                await ws.send_str(text)
                assert (await next_json(ws, "reply"))["state"] == "error"
            await ws.send_bytes(b"\x00\x01")
            assert "binary" in (await next_json(ws, "reply"))["reason"]
            # still alive: a good command goes out
            await ws.send_str(json.dumps({"type": "command", "req": 9, "rover": "rover1", "command": "stop"}))
            assert (await next_json(ws, "reply"))["state"] == "sent"
            assert [r.kind for r in broker.sent] == ["command"]
            await ws.send_str("y" * 100_000)   # over the WebSocket limit: closed with 1009, the server lives
            closing = await ws.receive()
            assert closing.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED)
            assert ws.close_code == aiohttp.WSCloseCode.MESSAGE_TOO_BIG
        async with client.ws_connect("/ws", headers=origin(client)) as again:
            assert (await next_json(again, "hello"))["control"] is True
        assert server.counts["ws: refused"] >= len(hostile) + 1


@pytest.mark.asyncio
async def test_the_feed_pushes_broker_updates_and_conflates_for_a_slow_page(tmp_path: Path) -> None:
    async with running(tmp_path, login=False) as (client, server, _), \
            client.ws_connect("/ws", headers=origin(client)) as ws:
        await next_json(ws, "hello")
        for i in range(200):   # faster than the page reads: only the newest reaches it
            server.deliver(server.model.feed("rover-iba/rover1/state", json.dumps(
                {"t_s": float(i), "x_m": float(i), "y_m": 0.0}).encode(), float(i)))  # type: ignore[arg-type]
        got: list[float] = []
        async with asyncio.timeout(10):
            while not got or got[-1] != 199.0:
                msg = json.loads((await ws.receive()).data)
                got += [it["s"]["t_s"] for it in msg.get("items", []) if it["k"] == "state"]
        assert len(got) < 50 and got == sorted(got)
