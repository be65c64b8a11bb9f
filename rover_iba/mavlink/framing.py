"""Sans-IO MAVLink 2 framing: bytes in, messages out, and messages in, bytes out.

One :class:`FrameCodec` per link (ArduPilot keeps a sequence number per channel). pymavlink's
parser does the CRC and length checks; this wrapper makes it total: every chunk of bytes either
yields messages or increments a drop counter, and no exception escapes. The counters are what
tests and the reliability figures read.
"""

from __future__ import annotations

from dataclasses import dataclass

from rover_iba.mavlink.dialect import MAVMessage, mavlink_module


@dataclass
class FrameCounters:
    received: int = 0
    bad_frames: int = 0      # CRC or length errors, garbage between frames
    unknown_ids: int = 0     # well-formed frames whose id the dialect does not know
    sent: int = 0


class FrameCodec:
    """Parses a byte stream into messages and packs messages with this link's sequence."""

    def __init__(self, system_id: int, component_id: int) -> None:
        self._mav = mavlink_module.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.counters = FrameCounters()

    @property
    def system_id(self) -> int:
        return int(self._mav.srcSystem)

    @system_id.setter
    def system_id(self, value: int) -> None:
        self._mav.srcSystem = value

    def feed(self, data: bytes) -> list[MAVMessage]:
        out: list[MAVMessage] = []
        try:
            parsed = self._mav.parse_buffer(data)
        except Exception:  # pymavlink raises a variety of types on hostile input
            self.counters.bad_frames += 1
            self._mav.buf = bytearray()
            self._mav.buf_index = 0
            self._mav.expected_length = mavlink_module.HEADER_LEN_V1 + 2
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
