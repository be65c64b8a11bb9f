"""UDP datagrams with the kernel's receive stamp, in this process's monotonic clock.

Linux stamps each datagram as it arrives (SO_TIMESTAMPNS, CLOCK_REALTIME); the stamp survives
however long the datagram then waits in the socket's buffer for a process that is not being
scheduled. :func:`stamped_recv` turns it into time.monotonic() seconds, so it compares with
everything else the service times. Linux switches stamping on lazily once the first socket on
the machine asks for it, so datagrams in the first moments after a link opens may be stamped
when they are read. Where the kernel gives no stamp (the option refused) or the
stamp cannot be trusted (the realtime clock stepped between the stamp and the read: an NTP
sync on a Pi without a real-time clock), the read time stands in: no worse than before. The
service runs on Linux (recvmsg and its ancillary data are POSIX).
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time
from typing import Any

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)   # 35 on Linux (SO_TIMESTAMPNS_OLD)
_STAMP_SPACE = socket.CMSG_SPACE(16)
MAX_WAIT_S = 10.0   # a datagram "older" than this is a clock step, not a wait: dated by its read
MAX_DATAGRAM = 65536
_buffers = threading.local()   # one receive buffer per thread, reused for every datagram


def _buffer() -> tuple[bytearray, memoryview]:
    got: tuple[bytearray, memoryview] | None = getattr(_buffers, "buf", None)
    if got is None:
        raw = bytearray(MAX_DATAGRAM)
        got = (raw, memoryview(raw))
        _buffers.buf = got
    return got


def stamped_socket(local: tuple[str, int], blocking: bool = False) -> socket.socket:
    """A UDP socket bound to ``local`` (IPv4, or IPv6 for an address with a colon) that asks
    the kernel for receive stamps (if it can)."""
    family = socket.AF_INET6 if ":" in local[0] else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        with contextlib.suppress(OSError):   # no stamps: stamped_recv falls back to the read time
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        sock.setblocking(blocking)
        sock.bind(local)
    except OSError:
        sock.close()
        raise
    return sock


def kernel_stamp(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    """The receive stamp (CLOCK_REALTIME seconds) in a recvmsg's ancillary data, or None. The
    timespec is two 64-bit fields on a 64-bit userland and two 32-bit ones on a 32-bit one
    (Raspberry Pi OS armhf)."""
    for level, kind, raw in ancillary:
        if level != socket.SOL_SOCKET or kind != SO_TIMESTAMPNS:
            continue
        if len(raw) >= 16:
            sec, nsec = struct.unpack("qq", raw[:16])
        elif len(raw) >= 8:
            sec, nsec = struct.unpack("ii", raw[:8])
        else:
            continue
        return float(sec) + float(nsec) * 1e-9
    return None


def stamped_recv(sock: socket.socket) -> tuple[bytes, tuple[Any, ...], float]:
    """One datagram, its sender, and when it arrived (time.monotonic seconds; never later than
    the read). Raises what ``recvmsg`` raises (BlockingIOError when a non-blocking socket is
    empty).

    The datagram is read into a buffer reused for every read and copied out at its own size:
    ``recvmsg(65536)`` would allocate 64 KiB from glibc's main heap for every datagram and
    shrink it (cheaper this way; no effect on the soak's memory was measurable,
    docs/reliability.md, Soak). A datagram longer than the buffer cannot reach us: 65,507 bytes
    is UDP's most over IPv4, and MAVLink frames are at most 280."""
    raw, view = _buffer()
    size, ancillary, _flags, addr = sock.recvmsg_into([raw], _STAMP_SPACE)
    data = bytes(view[:size])
    now_mono, now_real = time.monotonic(), time.time()
    stamp = kernel_stamp(ancillary)
    if stamp is None:
        return data, addr, now_mono
    waited = now_real - stamp
    if not 0.0 <= waited <= MAX_WAIT_S:
        return data, addr, now_mono
    return data, addr, now_mono - waited
