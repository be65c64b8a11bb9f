"""Who may see the map and who may steer: the listen rules, the password file, sessions. Sans-IO.

The rules (docs/fleet-map.md):

* Without ``--passwd`` the server listens on loopback only and every page is a view: no goal,
  no command. Any other address without a password file is refused at start.
* With ``--passwd FILE`` every page needs a login, on any address; a logged-in session may
  steer unless the server runs with ``--view-only``.
* A listen address other than loopback also needs TLS (``--cert``/``--key``) unless
  ``--http-insecure`` says otherwise, since the login would cross the network in clear (the
  same rule as the bridge's ``--mqtt-insecure``).

The password file has the broker's format, so ``mosquitto_passwd`` can write it: one
``user:$7$ITERATIONS$SALT$HASH`` line per user, PBKDF2-HMAC-SHA512 with base64 salt and hash
(mosquitto 2.x, ``src/password_mosq.c``), or the older ``$6$SALT$HASH`` (one SHA-512 of password
then salt) that mosquitto 1.6 wrote. :func:`hash_password` writes ``$7$`` with 210,000
iterations, the OWASP Password Storage Cheat Sheet's figure for PBKDF2-HMAC-SHA512 (mosquitto's
own default is 101). The broker's credentials are never here: the server logs in to the broker
as the operator from its own environment or config, and no page ever sees them.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import os
import secrets
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from rover_iba.errors import ConfigError
from rover_iba.mqtt.connection import is_loopback

PBKDF2_ITERATIONS = 210_000
MAX_ITERATIONS = 10_000_000
SESSION_IDLE_S = 12 * 3600.0
MAX_SESSIONS = 1000
LOGIN_BURST = 5
LOGIN_PER_S = 0.2            # then one try every 5 s from one address
MAX_ADDRESSES = 1000
USERNAME_CHARS = 64


@dataclass(frozen=True)
class Access:
    """What the server offers, decided once at start (:func:`access_rules`)."""

    login_required: bool
    control: bool           # a logged-in session may send goals and commands
    tls: bool

    def may_view(self, user: str | None) -> bool:
        return user is not None or not self.login_required

    def may_control(self, user: str | None) -> bool:
        return self.control and self.login_required and user is not None


def access_rules(listen_host: str, passwd: str | None, tls: bool, http_insecure: bool, view_only: bool,
                 source: str = "web") -> Access:
    """The rules for a listen address, or a ConfigError naming the flag that is missing."""
    if not is_loopback(listen_host):
        if passwd is None:
            raise ConfigError(source, "--listen", f"{listen_host} is not loopback: give --passwd FILE so that "
                              "every page needs a login")
        if not tls and not http_insecure:
            raise ConfigError(source, "--listen", f"{listen_host} is not loopback: give --cert and --key (HTTPS), "
                              "or --http-insecure to send logins in clear")
    return Access(login_required=passwd is not None, control=passwd is not None and not view_only, tls=tls)


def hash_password(password: str, iterations: int = PBKDF2_ITERATIONS, salt: bytes | None = None) -> str:
    """A ``$7$`` entry (PBKDF2-HMAC-SHA512, 12-byte salt, 64-byte hash), as mosquitto_passwd writes."""
    salt = os.urandom(12) if salt is None else salt
    digest = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, iterations, 64)
    return f"$7${iterations}${base64.b64encode(salt).decode()}${base64.b64encode(digest).decode()}"


def check_password(password: str, entry: str) -> bool:
    """Whether ``password`` matches a ``$7$`` or ``$6$`` entry (False for any malformed one)."""
    parts = entry.split("$")
    try:
        if len(parts) == 5 and parts[:2] == ["", "7"]:
            iterations = int(parts[2])
            salt, digest = base64.b64decode(parts[3], validate=True), base64.b64decode(parts[4], validate=True)
            if not 1 <= iterations <= MAX_ITERATIONS or not digest:
                return False
            mine = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, iterations, len(digest))
        elif len(parts) == 4 and parts[:2] == ["", "6"]:
            salt, digest = base64.b64decode(parts[2], validate=True), base64.b64decode(parts[3], validate=True)
            mine = hashlib.sha512(password.encode() + salt).digest()
        else:
            return False
    except (ValueError, binascii.Error):
        return False
    return hmac.compare_digest(mine, digest)


class PasswordFile:
    """``user:hash`` lines; blank lines and ``#`` comments skipped. Read once at start."""

    def __init__(self, entries: dict[str, str]) -> None:
        self.entries = entries
        self._dummy = hash_password(secrets.token_hex(8), iterations=PBKDF2_ITERATIONS)

    @classmethod
    def load(cls, path: str | Path, source: str = "--passwd") -> PasswordFile:
        try:
            lines = Path(path).read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(source, str(path), f"cannot read: {exc}") from None
        entries: dict[str, str] = {}
        for number, line in enumerate(lines, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            user, sep, entry = line.partition(":")
            if not sep or not user or not entry.startswith(("$7$", "$6$")):
                raise ConfigError(source, f"{path}:{number}", "expected user:$7$... (mosquitto_passwd or "
                                  "rover-iba-fleet passwd writes such lines)")
            entries[user] = entry
        if not entries:
            raise ConfigError(source, str(path), "no users")
        return cls(entries)

    def verify(self, user: str, password: str) -> bool:
        """Unknown users cost the same hash as known ones, so timing does not tell who exists."""
        entry = self.entries.get(user)
        ok = check_password(password, entry if entry is not None else self._dummy)
        return ok and entry is not None


class Sessions:
    """Random session tokens (256 bits) in memory, each ending after SESSION_IDLE_S unused;
    at most MAX_SESSIONS, the least recently used dropped first."""

    def __init__(self, idle_s: float = SESSION_IDLE_S, max_sessions: int = MAX_SESSIONS) -> None:
        self.idle_s = idle_s
        self.max_sessions = max_sessions
        self._tokens: OrderedDict[str, tuple[str, float]] = OrderedDict()

    def create(self, user: str, now_s: float) -> str:
        token = secrets.token_urlsafe(32)
        self._tokens[token] = (user, now_s)
        while len(self._tokens) > self.max_sessions:
            self._tokens.popitem(last=False)
        return token

    def user(self, token: str | None, now_s: float) -> str | None:
        """The session's user, and the session refreshed; None for an unknown or expired token."""
        if not token:
            return None
        found = self._tokens.get(token)
        if found is None:
            return None
        user, last_s = found
        if now_s - last_s > self.idle_s:
            del self._tokens[token]
            return None
        self._tokens[token] = (user, now_s)
        self._tokens.move_to_end(token)
        return user

    def end(self, token: str | None) -> None:
        if token:
            self._tokens.pop(token, None)


class LoginLimiter:
    """A token bucket per client address: LOGIN_BURST tries, then one every 1 / LOGIN_PER_S s."""

    def __init__(self, burst: int = LOGIN_BURST, per_s: float = LOGIN_PER_S,
                 max_addresses: int = MAX_ADDRESSES) -> None:
        self.burst, self.per_s, self.max_addresses = burst, per_s, max_addresses
        self._buckets: OrderedDict[str, tuple[float, float]] = OrderedDict()

    def allow(self, address: str, now_s: float) -> bool:
        tokens, last_s = self._buckets.pop(address, (float(self.burst), now_s))
        tokens = min(float(self.burst), tokens + max(0.0, now_s - last_s) * self.per_s)
        allowed = tokens >= 1.0
        self._buckets[address] = (tokens - 1.0 if allowed else tokens, now_s)
        while len(self._buckets) > self.max_addresses:
            self._buckets.popitem(last=False)
        return allowed


def valid_username(user: str) -> bool:
    return 0 < len(user) <= USERNAME_CHARS and ":" not in user and user.isprintable() and user.strip() == user


def host_allowed(host_header: str | None, listen_host: str, port: int) -> bool:
    """The Host header names this server. On loopback it must be the listen address,
    ``localhost`` or 127.0.0.1 with our port: a page served under another name (DNS rebinding, a
    hostile site's name pointed at 127.0.0.1) is refused. A server on another address needs a
    login on every page, so any name that reaches it will do."""
    if not host_header:
        return False
    if not is_loopback(listen_host):
        return True
    names = {f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}", f"{listen_host}:{port}",
             f"[{listen_host}]:{port}"}
    return host_header.lower() in names


def origin_allowed(origin: str | None, host_header: str | None, tls: bool) -> bool:
    """A WebSocket or a login POST comes from this server's own page: the Origin header is exactly
    our scheme and Host. Browsers always send Origin on a WebSocket handshake and on a POST, so a
    page on another site cannot use a session opened here."""
    if not origin or not host_header:
        return False
    return origin.lower() == f"{'https' if tls else 'http'}://{host_header.lower()}"
