"""Sans-IO MAVLink 2 framing: bytes in, messages out, and messages in, bytes out.

One :class:`FrameCodec` per link (ArduPilot keeps a sequence number per channel). pymavlink's
parser does the CRC and length checks; this wrapper makes it total: every chunk of bytes either
yields messages or increments a drop counter, and no exception escapes. The counters are what
tests and the reliability figures read.

With a :class:`~rover_iba.mavlink.signing.Signing`, every frame is cut out and verified before
pymavlink sees it (signature first, then the stream's timestamp), unsigned frames are dropped
but for the allowlist, and every frame sent is signed.
"""

from __future__ import annotations

from dataclasses import dataclass

from rover_iba.mavlink.dialect import MAVMessage, mavlink_module
from rover_iba.mavlink.signing import FrameSplitter, Signing, is_signed, message_id, signing_timestamp


@dataclass
class FrameCounters:
    received: int = 0
    bad_frames: int = 0      # CRC or length errors, garbage between frames
    unknown_ids: int = 0     # well-formed frames whose id the dialect does not know
    sent: int = 0
    unsigned: int = 0        # with signing: unsigned frames not on the allowlist
    bad_signatures: int = 0  # with signing: signature does not match the key
    replayed: int = 0        # with signing: timestamp not newer than the stream's last
    stale_streams: int = 0   # with signing: a new stream more than a minute behind
    junk_bytes: int = 0      # with signing: bytes outside any frame


MAX_REJECTS_PER_CHUNK = 32   # rejected candidate frames in one chunk before the rest is junk
_COUNTER = {"bad_signature": "bad_signatures", "replayed": "replayed", "stale_stream": "stale_streams"}


class FrameCodec:
    """Parses a byte stream into messages and packs messages with this link's sequence."""

    def __init__(self, system_id: int, component_id: int, signing: Signing | None = None) -> None:
        # two pymavlink objects: the parser never holds the key (its own check is the one that
        # stores a timestamp before verifying, see signing.py); the sender signs
        self._mav = mavlink_module.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._rx = mavlink_module.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._rx.robust_parsing = True
        self.signing = signing
        self._splitter = FrameSplitter()
        if signing is not None:
            self._mav.signing.secret_key = signing.key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = signing.link_id
            self._mav.signing.timestamp = signing.timestamp
        self.counters = FrameCounters()

    @property
    def system_id(self) -> int:
        return int(self._mav.srcSystem)

    @system_id.setter
    def system_id(self, value: int) -> None:
        self._mav.srcSystem = value

    def feed(self, data: bytes, datagram: bool = False) -> list[MAVMessage]:
        """Messages from ``data``. ``datagram``: ``data`` is one UDP datagram, which holds
        whole frames only, so nothing left over may join the next one (with signing, a byte of
        injected junk then cannot cost the genuine frame after it)."""
        if self.signing is None:
            got = self._parse(data)
            if datagram and self._rx.buf_len() > 0:   # a torn frame's start must not eat the next datagram's
                self.counters.junk_bytes += self._rx.buf_len()
                self._reset_parser()
            return got
        out: list[MAVMessage] = []
        sp = self._splitter
        sp.push(data)
        rejected = 0
        while (frame := sp.next_frame()) is not None:
            if rejected >= MAX_REJECTS_PER_CHUNK:   # a datagram of junk must not cost a hash per byte
                sp.junk_bytes += len(sp.buf)
                sp.buf.clear()
                break
            if is_signed(frame):
                why = self.signing.verify(frame)
                if why is not None:
                    setattr(self.counters, _COUNTER[why], getattr(self.counters, _COUNTER[why]) + 1)
                    rejected += 1
                    sp.consume(1)  # a frame may start inside one that failed
                    continue
            elif message_id(frame) not in self.signing.allow_unsigned:
                self.counters.unsigned += 1
                rejected += 1
                sp.consume(1)  # junk that looks like a header may hide a real frame behind it
                continue
            got = self._parse(frame)
            self._reset_parser()  # whole frames only: nothing half-read may linger in pymavlink
            sp.consume(len(frame) if got or is_signed(frame) else 1)
            out.extend(got)
        if datagram and sp.buf:
            sp.junk_bytes += len(sp.buf)
            sp.buf.clear()
        self.counters.junk_bytes = sp.junk_bytes
        return out

    def _reset_parser(self) -> None:
        self._rx.buf = bytearray()
        self._rx.buf_index = 0
        self._rx.expected_length = mavlink_module.HEADER_LEN_V1 + 2

    def _parse(self, data: bytes) -> list[MAVMessage]:
        out: list[MAVMessage] = []
        try:
            parsed = self._rx.parse_buffer(data)
        except Exception:  # pymavlink raises a variety of types on hostile input
            self.counters.bad_frames += 1
            self._reset_parser()
            return out
        for msg in parsed or ():
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self.counters.bad_frames += 1
            elif kind.startswith("UNKNOWN"):
                self.counters.unknown_ids += 1
            else:
                self.counters.received += 1
                out.append(msg)
        return out

    def encode(self, msg: MAVMessage) -> bytes:
        if self.signing is not None:
            # signing timestamps only grow: the wall clock, or the newest genuine one heard if the
            # other end is ahead (a GPS-timed autopilot beside a companion without a real-time
            # clock; a SITL at a speed-up): the autopilot refuses a new stream >1 min behind its own
            sig = self._mav.signing
            sig.timestamp = max(sig.timestamp, signing_timestamp(self.signing.wall()), self.signing.timestamp)
        buf: bytes = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self.counters.sent += 1
        return buf

    def encode_as(self, msg: MAVMessage, component_id: int) -> bytes:
        """Pack as another component of the same system (e.g. a lidar bridge on the vehicle)."""
        own = self._mav.srcComponent
        self._mav.srcComponent = component_id
        try:
            return self.encode(msg)
        finally:
            self._mav.srcComponent = own
