"""The SITL's transports: TCP server, UDP outputs and a pseudo-terminal, plus the tlog.

Each transport is a :class:`Link` with its own :class:`FrameCodec` (own sequence numbers and
parser state, as an ArduPilot channel has). Writes never block the simulation: a client that
does not read loses frames (counted in ``dropped_writes``), it never stalls the vehicle.
"""

from __future__ import annotations

import asyncio
import errno
import os
import socket
import struct
import tty
from collections.abc import Callable
from typing import BinaryIO, cast

from rover_iba.mavlink.framing import FrameCodec

MAX_TCP_BACKLOG_BYTES = 1 << 20
Receiver = Callable[["Link", bytes], None]


class Link:
    """One MAVLink channel of the vehicle."""

    datagram = False  # reads are whole UDP datagrams

    def __init__(self, link_id: int, name: str, system_id: int) -> None:
        self.id = link_id
        self.name = name
        self.codec = FrameCodec(system_id, 1)
        self.dropped_writes = 0
        self.closed = False

    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.closed = True


class TcpLink(Link, asyncio.Protocol):
    def __init__(self, link_id: int, system_id: int, receive: Receiver,
                 opened: Callable[[Link], None], lost: Callable[[Link], None]) -> None:
        Link.__init__(self, link_id, f"tcp#{link_id}", system_id)
        self._receive, self._opened, self._lost = receive, opened, lost
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)
        peer = self.transport.get_extra_info("peername")
        self.name = f"tcp:{peer[0]}:{peer[1]}" if peer else self.name
        self._opened(self)

    def data_received(self, data: bytes) -> None:
        self._receive(self, data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.closed = True
        self._lost(self)

    def write(self, data: bytes) -> None:
        t = self.transport
        if t is None or t.is_closing():
            return
        if t.get_write_buffer_size() > MAX_TCP_BACKLOG_BYTES:
            self.dropped_writes += 1
            return
        t.write(data)

    def close(self) -> None:
        super().close()
        if self.transport is not None:
            self.transport.close()


class UdpLink(Link):
    """Sends to the --out address and to every address that has sent us something.

    A plain non-blocking socket read with ``loop.add_reader``, every waiting datagram at each
    wake-up: asyncio's datagram transport reads one datagram per event-loop turn, so a SITL that
    was behind its schedule (stepping up to MAX_STEPS_PER_WAKE per turn) took one command per
    two simulated seconds and left a client's commands unanswered."""

    datagram = True

    def __init__(self, link_id: int, system_id: int, address: tuple[str, int], receive: Receiver) -> None:
        Link.__init__(self, link_id, f"udp:{address[0]}:{address[1]}", system_id)
        self.peers: list[tuple[str, int]] = [address]
        self._receive = receive
        self.sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    def open(self, loop: asyncio.AbstractEventLoop) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        sock.bind((self.peers[0][0], 0))
        self.sock, self._loop = sock, loop
        loop.add_reader(sock, self._readable)

    def _readable(self) -> None:
        while self.sock is not None:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.dropped_writes += 1   # e.g. ECONNREFUSED when nobody listens yet: keep going
                continue
            peer = (str(addr[0]), int(addr[1]))
            if peer not in self.peers:
                self.peers.append(peer)
            self._receive(self, data)

    def write(self, data: bytes) -> None:
        if self.sock is None or self.closed:
            return
        for peer in self.peers:
            try:
                self.sock.sendto(data, peer)
            except OSError:
                self.dropped_writes += 1   # a full buffer or nobody listening: the frame is lost

    def close(self) -> None:
        super().close()
        if self.sock is not None:
            if self._loop is not None:
                self._loop.remove_reader(self.sock)
            self.sock.close()
            self.sock = None


class PtyLink(Link):
    """A pseudo-terminal: clients open ``path`` as a serial port (any baud rate)."""

    def __init__(self, link_id: int, system_id: int, receive: Receiver, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__(link_id, "pty", system_id)
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.name = f"pty:{self.path}"
        os.set_blocking(self.master, False)
        self._receive = receive
        self._loop = loop
        loop.add_reader(self.master, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self.master, 65536)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # no client has the terminal open right now
                return
            raise
        if data:
            self._receive(self, data)

    def write(self, data: bytes) -> None:
        try:
            n = os.write(self.master, data)
        except (BlockingIOError, OSError):
            self.dropped_writes += 1
            return
        if n < len(data):
            self.dropped_writes += 1  # the rest is lost; the reader's parser resynchronises

    def close(self) -> None:
        if self.closed:
            return
        super().close()
        self._loop.remove_reader(self.master)
        os.close(self.master)
        os.close(self._slave)


class TlogLink(Link):
    """A telemetry log: each frame prefixed by its 64-bit big-endian Unix time in microseconds.

    That is the format MAVProxy writes and pymavlink's ``mavutil.mavlink_connection(*.tlog)``
    and ``mavlogdump.py`` read. The log sees default-rate telemetry plus every frame clients send.
    """

    def __init__(self, link_id: int, system_id: int, path: str, clock_us: Callable[[], int]) -> None:
        super().__init__(link_id, f"tlog:{path}", system_id)
        self._file: BinaryIO = open(path, "wb")  # noqa: SIM115 (closed in close())
        self._clock_us = clock_us

    def write(self, data: bytes) -> None:
        if not self.closed:
            self._file.write(struct.pack(">Q", self._clock_us()) + data)

    def close(self) -> None:
        if not self.closed:
            super().close()
            self._file.close()
