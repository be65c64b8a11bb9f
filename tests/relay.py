"""A UDP relay between a genuine autopilot and the service that records what passed and when.

Times are the kernel's receive stamps (SO_TIMESTAMPNS, CLOCK_REALTIME), not the moment this
thread got round to reading, and a frame forwarded to the service is stamped just before its
send and once the send has returned.
On a loaded machine the test process (and this thread, which shares its GIL) can fall seconds
behind; with the kernel's stamps the order "autopilot frame reached the service, then the
service sent X" still holds, whatever the scheduler did to the relay.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rover_iba.link.stamps import kernel_stamp, stamped_socket
from rover_iba.mavlink.framing import FrameCodec
from sitl.ports import free_udp_port


@dataclass(frozen=True)
class Passed:
    arrived_s: float     # kernel receive time at the relay (CLOCK_REALTIME)
    forwarded_s: float   # when the relay began to send it on (before the send call)...
    delivered_s: float   # ...and when that call had returned: the frame was in the receiver's socket
    sitl_ms: int         # newest time_boot_ms seen from the autopilot by then
    source_port: int
    msg: Any


def _recv(s: socket.socket) -> tuple[bytes, tuple[str, int], float | None]:
    """A datagram, its sender and the kernel's receive stamp (None if the kernel gave none)."""
    data, anc, _flags, addr = s.recvmsg(65536, socket.CMSG_SPACE(16))
    return data, addr, kernel_stamp(anc)


class Relay:
    """Listens on ``outer_port`` (where the autopilot, and any sensors, send), forwards to the
    service at ``service_port``; the service's replies go to ``autopilot_addr``, or to whoever
    last sent on the outer side when that is None."""

    def __init__(self, outer_port: int, autopilot_addr: tuple[str, int] | None = None) -> None:
        self.outer = stamped_socket(("127.0.0.1", outer_port), blocking=True)
        self.inner = stamped_socket(("127.0.0.1", 0), blocking=True)
        self.service_port = free_udp_port()
        self.autopilot_addr = autopilot_addr
        self._peer = autopilot_addr
        self.from_outer: list[Passed] = []
        self.from_service: list[Passed] = []
        self._rx_outer, self._rx_svc = FrameCodec(1, 1), FrameCodec(1, 191)
        self.sitl_ms = 0
        self.unstamped = 0      # datagrams the kernel gave no stamp for (read time used: tests assert 0)
        self._run = True
        self._thread = threading.Thread(target=self._pump, daemon=True, name="relay")
        self._thread.start()

    def _pump(self) -> None:
        while self._run:
            ready, _, _ = select.select([self.outer, self.inner], [], [], 0.05)
            for s in ready:
                data, addr, stamp = _recv(s)
                if stamp is None:
                    self.unstamped += 1
                arrived = time.time() if stamp is None else stamp
                # "forwarded" is stamped before the send: nothing the service sends after it has
                # the frame can fall before that stamp. "delivered" is stamped once the send has
                # returned (a loopback datagram is in the receiver's socket by then): nothing the
                # service sent before it had the frame can fall after it. Between the two, this
                # thread may have waited for the GIL or the CPU: a window, measured, not assumed
                if s is self.outer:
                    if self.autopilot_addr is None:
                        self._peer = addr
                    sent = time.time()
                    self.inner.sendto(data, ("127.0.0.1", self.service_port))
                    done = time.time()
                    for m in self._rx_outer.feed(data, datagram=True):
                        self.sitl_ms = max(self.sitl_ms, int(getattr(m, "time_boot_ms", 0) or 0))
                        self.from_outer.append(Passed(arrived, sent, done, self.sitl_ms, int(addr[1]), m))
                elif self._peer is not None:
                    sent = time.time()
                    self.outer.sendto(data, self._peer)
                    done = time.time()
                    self.from_service += [Passed(arrived, sent, done, self.sitl_ms, int(addr[1]), m)
                                          for m in self._rx_svc.feed(data, datagram=True)]

    def first_from_autopilot(self, match: Callable[[Any], bool], after: Callable[[Any], bool] | None = None,
                             system: int = 1, component: int = 1) -> Passed | None:
        """The first frame from the autopilot (``system``, ``component``: not the ground
        station's frames it routes here) that matches, after one that matches ``after`` if given."""
        armed = after is None
        for p in self.from_outer:
            if (p.msg.get_srcSystem(), p.msg.get_srcComponent()) != (system, component):
                continue
            if not armed:
                armed = bool(after is not None and after(p.msg))
            elif match(p.msg):
                return p
        return None

    def service_sent_after(self, t_s: float, kind: str) -> list[Passed]:
        """Frames of ``kind`` from the service that reached the relay after wall time ``t_s``."""
        return [p for p in self.from_service if p.msg.get_type() == kind and p.arrived_s > t_s]

    def close(self) -> None:
        self._run = False
        self._thread.join(2)
        self.outer.close()
        self.inner.close()


# The service's tick applies every frame its link holds before it judges (Vehicle.drain), so
# after a frame is in its socket one setpoint can follow: the tick under way, which had drained
# before the frame came. One more is allowed for a loopback datagram the kernel hands over a
# moment after the relay's send returned. More means the service judged without a frame it had:
# before drain, a tick released late ran ahead of the loop's reader and acted on frames two turns
# old (3 setpoints after ArduPilot's MANUAL in a CI run; tests/test_service_unit.py). A starved
# service sends nothing while it waits to run: load alone adds none.
SETPOINTS_IN_FLIGHT = 2
