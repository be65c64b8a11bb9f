"""Byte transports for the MAVLink link, driven by the asyncio loop.

Every transport has the same small surface: ``await open()``, ``send(bytes)`` (never blocks:
if the OS buffer is full the frame is dropped and counted; TCP first queues up to 1 MiB in
order), ``await recv()`` (raises :class:`LinkError` once the link is closed),
``recv_nowait()`` (what is already received, or None), ``poll()`` (take in what the OS holds
now: UDP, TCP and serial) and ``close()``. :class:`MemoryTransport` is the in-memory twin used
by tests.

After each ``recv()`` or ``recv_nowait()``, ``arrival_s`` says when that chunk reached this
machine (time.monotonic seconds): for UDP the kernel's receive stamp (the read time where the
kernel gives none), so a service that fell behind (a starved CPU, a pause) sees how old its data
really is instead of taking a queued datagram for news; None for streams (TCP, serial), dated
when they are read. A readable UDP socket is read until it is empty (up to ``UDP_BATCH``
datagrams), so a backlog is taken in at once, not one datagram per loop turn between control
ticks.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import threading
from collections import deque
from typing import Any, Protocol

from rover_iba.errors import LinkError
from rover_iba.link.endpoint import Endpoint, LinkKind
from rover_iba.link.stamps import stamped_recv, stamped_socket

_CLOSED = b""
UDP_BATCH = 256   # datagrams read per readable event at most (the loop's other work runs between)
TCP_READS = 16    # reads of up to 64 KiB per readable event at most (TCP)
TCP_BUFFER = 1 << 20   # bytes waiting for the kernel at most (TCP); a frame beyond is dropped
RESOLVE_WAIT_S = 30.0   # udpout: how long a host name may take to resolve at start-up
RESOLVE_TRY_S = 5.0     # how long a lookup is waited for before the wait is logged
log = logging.getLogger(__name__)


class Transport(Protocol):
    name: str
    dropped_sends: int
    datagram: bool   # recv() returns whole UDP datagrams (frames never span two)
    arrival_s: float | None   # when the chunk last returned by recv() arrived (time.monotonic)

    async def open(self) -> None: ...

    def send(self, data: bytes) -> None: ...

    async def recv(self) -> bytes: ...

    def recv_nowait(self) -> bytes | None:
        """A chunk already received (``arrival_s`` set as by recv), or None if there is none;
        LinkError once the link has closed and nothing is left."""

    def poll(self) -> None:
        """Take in, now, what the OS already holds for this link (a UDP socket's datagrams, a
        TCP socket's or serial port's bytes), as the loop's reader callback would at its next
        turn; nothing for a link fed directly (memory)."""

    def pending(self) -> int:
        """Chunks already received and not yet returned by recv()."""

    def confirm_source(self) -> None:
        """The last chunk received held a genuine frame from the autopilot: a listening UDP
        link replies to its sender from now on (nobody else can redirect it)."""

    def close(self) -> None: ...


class _Queued:
    """Received chunks in a queue; an empty chunk marks the end."""

    datagram = False

    def confirm_source(self) -> None:
        return None

    def __init__(self, name: str) -> None:
        self.name = name
        self.dropped_sends = 0
        self.arrival_s: float | None = None
        self._rx: asyncio.Queue[tuple[bytes, float | None]] = asyncio.Queue()
        self._closed = False

    def _deliver(self, data: bytes, arrival_s: float | None = None) -> None:
        if data and not self._closed:
            self._rx.put_nowait((data, arrival_s))

    def _end(self) -> None:
        if not self._closed:
            self._closed = True
            self._rx.put_nowait((_CLOSED, None))

    def pending(self) -> int:
        """Chunks received and not yet returned by recv()."""
        return self._rx.qsize()

    async def recv(self) -> bytes:
        if self._closed and self._rx.empty():
            raise LinkError(f"{self.name}: closed")
        return self._taken(await self._rx.get())

    def recv_nowait(self) -> bytes | None:
        if self._rx.empty():
            if self._closed:
                raise LinkError(f"{self.name}: closed")
            return None
        return self._taken(self._rx.get_nowait())

    def _taken(self, item: tuple[bytes, float | None]) -> bytes:
        data, self.arrival_s = item
        if data == _CLOSED:
            self._rx.put_nowait((_CLOSED, None))
            raise LinkError(f"{self.name}: closed")
        return data

    def poll(self) -> None:
        return None


def _lookup(loop: asyncio.AbstractEventLoop, host: str, port: int) -> asyncio.Future[Any]:
    """getaddrinfo on a daemon thread of its own: a lookup the resolver never answers then
    holds neither the loop's executor nor the process's exit (asyncio.run waits for its
    executor's threads; a daemon thread is simply left behind)."""
    future: asyncio.Future[Any] = loop.create_future()

    def settle(result: Any, error: BaseException | None) -> None:
        if future.done():
            return
        if error is not None:
            future.set_exception(error)
        else:
            future.set_result(result)

    def run() -> None:
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except (OSError, UnicodeError) as exc:
            with contextlib.suppress(RuntimeError):   # the loop has closed: nobody is waiting
                loop.call_soon_threadsafe(settle, None, exc)
            return
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(settle, infos, None)

    threading.Thread(target=run, name=f"resolve {host}", daemon=True).start()
    return future


class UdpTransport(_Queued):
    """``udpin``: listen, and reply to the sender of the last datagram that held a genuine
    autopilot frame (a stray datagram from elsewhere cannot redirect the setpoints);
    ``udpout``: send to a fixed address. A non-blocking socket read by the loop's reader
    callback, every datagram with the kernel's receive stamp."""

    datagram = True

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(str(endpoint))
        self.endpoint = endpoint
        # socket addresses as the kernel gives them: an IPv6 one keeps its flow info and scope
        self.peer: tuple[Any, ...] | None = None   # udpout: resolved in open()
        self.last_source: tuple[Any, ...] | None = None
        self._sources: deque[tuple[Any, ...]] = deque()
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._last_arrival_s = -math.inf

    def _taken(self, item: tuple[bytes, float | None]) -> bytes:
        data = super()._taken(item)   # the end of the link raises before a sender is taken
        self.last_source = self._sources.popleft() if self._sources else None
        return data

    def poll(self) -> None:
        self._readable()

    def confirm_source(self) -> None:
        if self.endpoint.kind is LinkKind.UDP_LISTEN and self.last_source is not None:
            self.peer = self.last_source

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        if self.endpoint.kind is LinkKind.UDP_LISTEN:
            local = (self.endpoint.host, self.endpoint.port)
        else:
            # the peer's address is looked up once here, never per send: a name lookup can block
            # the loop for seconds on a Pi whose resolver is not answering
            self.peer = await self._resolve(self.endpoint.host, self.endpoint.port)
            loopback = self.peer[0] in ("127.0.0.1", "::1")
            local = (("::1" if loopback else "::") if ":" in str(self.peer[0])
                     else ("127.0.0.1" if loopback else "0.0.0.0"), 0)
        try:
            self._sock = stamped_socket(local)
        except OSError as exc:
            raise LinkError(f"{self.name}: cannot bind {local[0]}:{local[1]}: {exc.strerror or exc}") from exc
        self._loop.add_reader(self._sock.fileno(), self._readable)

    async def _resolve(self, host: str, port: int) -> tuple[Any, ...]:
        """The first UDP address ``host`` names (IPv4 preferred, as a name like localhost may
        name both), as the whole socket address (an IPv6 link-local one keeps its scope, the
        interface it is on). A name that does not resolve yet (a resolver still starting at
        boot) is asked again for up to RESOLVE_WAIT_S; a lookup that does not answer is waited
        for, not abandoned for a new one (getaddrinfo has no timeout: each abandoned lookup
        would keep a thread)."""
        assert self._loop is not None
        deadline = self._loop.time() + RESOLVE_WAIT_S
        lookup: asyncio.Future[Any] | None = None
        while True:
            if lookup is None:
                lookup = _lookup(self._loop, host, port)
            left = deadline - self._loop.time()
            try:
                infos = await asyncio.wait_for(asyncio.shield(lookup), max(0.0, min(RESOLVE_TRY_S, left)))
                break
            except TimeoutError:
                why = "no answer"
            except (OSError, UnicodeError) as exc:
                why, lookup = str(exc) or type(exc).__name__, None
            if self._loop.time() + 1.0 > deadline:
                if lookup is not None:
                    lookup.cancel()
                raise LinkError(f"{self.name}: cannot resolve {host}: {why}")
            log.warning("%s: cannot resolve %s yet (%s); trying again", self.name, host, why)
            if lookup is None:
                await asyncio.sleep(1.0)
        infos.sort(key=lambda info: info[0] != socket.AF_INET)
        for family, _type, _proto, _name, addr in infos:
            if family in (socket.AF_INET, socket.AF_INET6):
                return tuple(addr)
        raise LinkError(f"{self.name}: {host} has no IPv4 or IPv6 address")

    def _readable(self) -> None:
        sock = self._sock
        for _ in range(UDP_BATCH):
            if sock is None or self._closed:
                return
            try:
                data, addr, arrival = stamped_recv(sock)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.dropped_sends += 1   # ICMP unreachable reported on a read: the peer is not there (yet)
                continue
            # a socket is first in, first out: two reads of two clocks must not reorder them
            arrival = self._last_arrival_s = max(arrival, self._last_arrival_s)
            if data:
                self._sources.append(tuple(addr))
                self._deliver(data, arrival)

    def send(self, data: bytes) -> None:
        if self._sock is None or self.peer is None or self._closed:
            self.dropped_sends += 1
            return
        try:
            self._sock.sendto(data, self.peer)
        except OSError:   # a full buffer (non-blocking), or an unreachable peer
            self.dropped_sends += 1

    def close(self) -> None:
        if self._sock is not None:
            if self._loop is not None:
                with contextlib.suppress(Exception):
                    self._loop.remove_reader(self._sock.fileno())
            self._sock.close()
            self._sock = None
        self._end()


class TcpTransport(_Queued):
    """A TCP client on a non-blocking socket of its own, read by the loop's reader callback (and
    by ``poll``, so the control tick takes in what the kernel holds, as for UDP). What the kernel
    will not take at once waits, in order, in a write buffer of at most TCP_BUFFER bytes; a frame
    that would overflow it is dropped whole and counted, so the stream never carries half a frame."""

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(str(endpoint))
        self.endpoint = endpoint
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._out = bytearray()

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        try:
            infos = await self._loop.getaddrinfo(self.endpoint.host, self.endpoint.port, type=socket.SOCK_STREAM)
        except (OSError, UnicodeError) as exc:
            raise LinkError(f"{self.name}: cannot resolve {self.endpoint.host}: {exc}") from exc
        why: OSError | None = None
        # every address the name gives, IPv4 first, as asyncio's open_connection did
        for family, kind, proto, _name, addr in sorted(infos, key=lambda info: info[0] != socket.AF_INET):
            sock = socket.socket(family, kind, proto)
            try:
                sock.setblocking(False)
                await self._loop.sock_connect(sock, addr)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError as exc:
                sock.close()
                why = exc
                continue
            except BaseException:
                sock.close()
                raise
            if self._closed:          # closed while connecting
                sock.close()
                return
            self._sock = sock
            self._loop.add_reader(sock.fileno(), self._readable)
            return
        raise LinkError(f"{self.name}: cannot connect: {(why.strerror or why) if why else 'no address'}")

    def poll(self) -> None:
        self._readable()

    def _readable(self) -> None:
        for _ in range(TCP_READS):
            if self._sock is None or self._closed:
                return
            try:
                data = self._sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.close()
                return
            if not data:           # the far end closed
                self.close()
                return
            self._deliver(data)

    def send(self, data: bytes) -> None:
        if self._sock is None or self._closed or len(self._out) + len(data) > TCP_BUFFER:
            self.dropped_sends += 1
            return
        if self._out:              # behind earlier bytes: keep the order
            self._out += data
            return
        try:
            sent = self._sock.send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self.dropped_sends += 1
            self.close()
            return
        if sent < len(data):
            self._out += data[sent:]
            assert self._loop is not None
            self._loop.add_writer(self._sock.fileno(), self._writable)

    def _writable(self) -> None:
        if self._sock is None:
            return
        try:
            sent = self._sock.send(self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.close()
            return
        del self._out[:sent]
        if not self._out and self._loop is not None:
            self._loop.remove_writer(self._sock.fileno())

    def close(self) -> None:
        if self._sock is not None:
            if self._loop is not None:
                with contextlib.suppress(Exception):
                    self._loop.remove_reader(self._sock.fileno())
                with contextlib.suppress(Exception):
                    self._loop.remove_writer(self._sock.fileno())
            if self._out:             # what the kernel takes now goes; the rest is counted
                with contextlib.suppress(OSError):
                    del self._out[:self._sock.send(self._out)]
                if self._out:
                    self.dropped_sends += 1
                    self._out.clear()
            self._sock.close()
            self._sock = None
        self._end()


class SerialTransport(_Queued):
    """A serial port (pyserial), read when the loop says its descriptor is readable."""

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(str(endpoint))
        self.endpoint = endpoint
        self._port: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def open(self) -> None:
        import serial  # pyserial: a runtime dependency, imported where it is used

        try:
            self._port = serial.Serial(self.endpoint.device, self.endpoint.baud, timeout=0, write_timeout=0)
        except (OSError, serial.SerialException) as exc:
            raise LinkError(f"{self.name}: cannot open: {exc}") from exc
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self._port.fileno(), self._readable)

    def poll(self) -> None:
        if self._port is not None:
            self._readable()

    def _readable(self) -> None:
        try:
            data = self._port.read(65536)
        except Exception:  # pyserial raises SerialException when the device goes away
            self.close()
            return
        if data:
            self._deliver(bytes(data))

    def send(self, data: bytes) -> None:
        if self._port is None:
            self.dropped_sends += 1
            return
        try:
            written = self._port.write(data)
        except Exception:  # a full buffer (write timeout 0) or a vanished device
            self.dropped_sends += 1
            return
        if written is not None and written < len(data):
            self.dropped_sends += 1

    def close(self) -> None:
        if self._port is not None and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._port.fileno())
            with contextlib.suppress(Exception):
                self._port.close()
            self._port = None
        self._end()


class MemoryTransport(_Queued):
    """One end of an in-memory link; ``pair()`` makes two connected ends."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.other: MemoryTransport | None = None

    @classmethod
    def pair(cls) -> tuple[MemoryTransport, MemoryTransport]:
        a, b = cls("memory-a"), cls("memory-b")
        a.other, b.other = b, a
        return a, b

    async def open(self) -> None:
        return None

    def send(self, data: bytes) -> None:
        if self.other is None or self.other._closed:
            self.dropped_sends += 1
            return
        self.other._deliver(data)

    def close(self) -> None:
        self._end()
        if self.other is not None:
            self.other._end()


def make_transport(endpoint: Endpoint) -> Transport:
    if endpoint.kind in (LinkKind.UDP_LISTEN, LinkKind.UDP_OUT):
        return UdpTransport(endpoint)
    if endpoint.kind is LinkKind.TCP:
        return TcpTransport(endpoint)
    return SerialTransport(endpoint)
