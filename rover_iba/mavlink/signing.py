"""MAVLink 2 message signing, verified before anything else is believed. Sans-IO.

The scheme (https://mavlink.io/en/guide/message_signing.html): a signed frame carries a 13-byte
block after its CRC: link id (1 byte), timestamp (6 bytes, little-endian, units of 10 us since
2015-01-01 00:00 UTC) and the first 6 bytes of SHA-256(secret key + every byte of the frame
before the signature). Each (link id, system, component) stream's timestamps must increase, and
a new stream may start at most one minute behind the newest timestamp seen (both as pymavlink
and ArduPilot do).

Why not pymavlink's check: pymavlink 2.4.50 (``MAVLink.check_signature``) stores a stream's
timestamp *before* it compares the signature, so one forged frame with a huge timestamp makes
every later genuine frame of that stream "old" and blocks the link for good. Here the signature
is compared first and nothing is stored for a frame that fails it.

Unsigned frames are dropped, except the message ids in :data:`UNSIGNED_ALLOWED`: RADIO_STATUS,
which SiK telemetry radios inject unsigned (ArduPilot accepts it unsigned for the same reason).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rover_iba.errors import ConfigError

STX_V1, STX_V2 = 0xFE, 0xFD
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
UNSIGNED_ALLOWED = frozenset({109})          # RADIO_STATUS
EPOCH_2015_S = 1_420_070_400
NEW_STREAM_WINDOW = 60 * 100_000             # one minute, in 10 us units


def signing_timestamp(unix_s: float) -> int:
    return max(0, int((unix_s - EPOCH_2015_S) * 100_000))


def load_key(path: str | Path, source: str = "signing key") -> bytes:
    """A 32-byte key from a file of 64 hex characters (MAVProxy's ``signing setup PASSPHRASE``
    key is SHA-256 of the passphrase: ``printf %s PASSPHRASE | sha256sum``)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii").strip()
        mode = p.stat().st_mode
    except (OSError, UnicodeDecodeError) as exc:
        why = getattr(exc, "strerror", None) or exc
        raise ConfigError(source, str(p), f"cannot read the key file: {why}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ConfigError(source, str(p), "expected 64 hexadecimal characters (a 32-byte key)")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(source, str(p), "the key file is readable by others: chmod 600 it")
    return key


def random_key() -> bytes:
    return os.urandom(32)


@dataclass
class Signing:
    """One link's signing state: the key, our link id and timestamp, and every stream's last
    accepted timestamp. The key is never part of ``repr``."""

    key: bytes = field(repr=False)
    link_id: int = 0
    timestamp: int = field(default_factory=lambda: signing_timestamp(time.time()))
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict, repr=False)
    allow_unsigned: frozenset[int] = UNSIGNED_ALLOWED
    wall: Callable[[], float] = field(default=time.time, repr=False)

    def signature(self, signed_part: bytes) -> bytes:
        return hashlib.sha256(self.key + signed_part).digest()[:6]

    def verify(self, frame: bytes) -> str | None:
        """Why a complete signed MAVLink 2 frame is refused (None: accepted). The signature is
        checked first; only a genuine frame may move a stream's timestamp."""
        if not hmac.compare_digest(self.signature(frame[:-6]), frame[-6:]):
            return "bad_signature"
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], frame[5], frame[6])
        last = self.streams.get(stream)
        if last is not None and ts <= last:
            return "replayed"
        if last is None and ts + NEW_STREAM_WINDOW < self.timestamp:
            return "stale_stream"
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        return None


class FrameSplitter:
    """Cuts a byte stream into whole MAVLink frames by their headers, so each can be verified
    before it is parsed. Junk between frames is counted, never raised."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.junk_bytes = 0

    def push(self, data: bytes) -> None:
        self.buf += data

    def next_frame(self) -> bytes | None:
        """The first whole frame at the head of the buffer, or None until more bytes arrive.
        The caller decides how far to advance (:meth:`consume`): past the frame, or one byte
        to look for a frame inside one that failed its check."""
        buf = self.buf
        i = 0
        while i < len(buf) and buf[i] not in (STX_V1, STX_V2):
            i += 1
        if i:
            self.junk_bytes += i
            del buf[:i]
        if not buf:
            return None
        if buf[0] == STX_V2:
            if len(buf) < 10:
                return None
            total = 12 + buf[1] + (SIGNATURE_LEN if buf[2] & IFLAG_SIGNED else 0)
        else:
            if len(buf) < 6:
                return None
            total = 8 + buf[1]
        if len(buf) < total:
            return None
        return bytes(buf[:total])

    def consume(self, n: int) -> None:
        del self.buf[:n]


def message_id(frame: bytes) -> int:
    if frame[0] == STX_V2:
        return int.from_bytes(frame[7:10], "little")
    return frame[5]


def is_signed(frame: bytes) -> bool:
    return frame[0] == STX_V2 and bool(frame[2] & IFLAG_SIGNED)
