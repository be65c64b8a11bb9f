"""UDP datagrams with the kernel's receive stamp, in this process's monotonic clock.

Linux stamps each datagram as it arrives (SO_TIMESTAMPNS, CLOCK_REALTIME); the stamp survives
however long the datagram then waits in the socket's buffer for a process that is not being
scheduled. :func:`stamped_recv` turns it into time.monotonic() seconds, so it compares with
everything else the service times. Where the kernel gives no stamp (another OS, the option
refused) the read time stands in: no worse than before.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import time

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)   # 35 on Linux
_STAMP_SPACE = socket.CMSG_SPACE(16)
MAX_WAIT_S = 60.0   # a realtime clock stepped between the stamp and now cannot age a datagram more


def stamped_socket(local: tuple[str, int], blocking: bool = False) -> socket.socket:
    """A UDP socket bound to ``local`` that asks the kernel for receive stamps (if it can)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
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
    """The receive stamp (CLOCK_REALTIME seconds) in a recvmsg's ancillary data, or None."""
    for level, kind, raw in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= 16:
            sec, nsec = struct.unpack("qq", raw[:16])
            return float(sec) + float(nsec) * 1e-9
    return None


def stamped_recv(sock: socket.socket) -> tuple[bytes, tuple[str, int], float]:
    """One datagram, its sender, and when it arrived (time.monotonic seconds; never later than
    now). Raises what ``recvmsg`` raises (BlockingIOError when a non-blocking socket is empty)."""
    data, ancillary, _flags, addr = sock.recvmsg(65536, _STAMP_SPACE)
    now_mono = time.monotonic()
    stamp = kernel_stamp(ancillary)
    if stamp is None:
        return data, addr, now_mono
    waited = time.time() - stamp
    return data, addr, now_mono - min(max(waited, 0.0), MAX_WAIT_S)

