"""The scripted client's side of the wire: two channels and a simulated clock.

An autopilot under test (ArduPilot's own SITL started with ``--serial0 udpclient:...`` and
``--serial1 udpclient:...``, or the bundled SITL with two ``--out udp:...``) sends to two UDP
ports on 127.0.0.1 that this module listens on (:class:`Channel`); replies go back to the
address each datagram came from, so the autopilot sees two MAVLink channels, as ArduPilot's
udpclient ports are. The bundled SITL can also run in this process, stepped by the wire
(:class:`MemoryChannel` and a ``stepper``, see ``sitl/rigs/lockstep.py``): the same datagrams,
no sockets, and simulated time that moves only when the client has done its work.

Time is simulated time only: the clock is the newest ``time_boot_ms`` the autopilot (system 1,
component 1) has sent on either channel, and every message received is stamped with the clock
as it stood on arrival. Nothing here reads the wall clock except to give up on a dead
autopilot (``wall_limit_s``), so a slow or busy host changes no recorded figure beyond the
clock's resolution (the script asks for SYSTEM_TIME at 20 Hz: 0.05 s).
"""

from __future__ import annotations

import contextlib
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from rover_iba.mavlink.dialect import MAVMessage
from rover_iba.mavlink.framing import FrameCodec

AUTOPILOT = (1, 1)


class AutopilotGone(RuntimeError):
    """The autopilot sent nothing for too long (wall clock): the recording cannot go on."""


@dataclass
class Arrival:
    t_s: float             # simulated clock when it arrived
    channel: str
    msg: MAVMessage
    before_clock: bool = False   # came before any time_boot_ms: t_s is the first clock value, an upper bound

    @property
    def src(self) -> tuple[int, int]:
        return int(self.msg.get_srcSystem()), int(self.msg.get_srcComponent())

    @property
    def kind(self) -> str:
        return str(self.msg.get_type())


class Channel:
    """One UDP port the autopilot sends to; sends from any identity (system, component)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = int(self.sock.getsockname()[1])
        self.peer: tuple[str, int] | None = None
        self._rx = FrameCodec(255, 190)
        self._tx: dict[tuple[int, int], FrameCodec] = {}

    def send(self, msg: MAVMessage, identity: tuple[int, int]) -> None:
        """Send as ``identity``; silently nothing before the autopilot has sent us a datagram."""
        self.send_many([msg], identity)

    def send_many(self, msgs: list[MAVMessage], identity: tuple[int, int]) -> None:
        """Several frames in one datagram (a lidar sweep), as a serial bridge would burst them."""
        if self.peer is None:
            return
        codec = self._tx.get(identity)
        if codec is None:
            codec = self._tx[identity] = FrameCodec(*identity)
        data = b"".join(codec.encode(m) for m in msgs)
        with contextlib.suppress(OSError):   # the autopilot went away; the wall limit ends the run
            self.sock.sendto(data, self.peer)

    def receive(self) -> list[MAVMessage]:
        out: list[MAVMessage] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            self.peer = (str(addr[0]), int(addr[1]))
            out.extend(m for m in self._rx.feed(data, datagram=True) if m.get_type() != "BAD_DATA")

    def close(self) -> None:
        self.sock.close()


class MemoryChannel:
    """A channel to an autopilot in this process: datagrams in ``to_autopilot`` and
    ``from_autopilot``, moved by the stepper."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.to_autopilot: list[bytes] = []
        self.from_autopilot: list[bytes] = []
        self._rx = FrameCodec(255, 190)
        self._tx: dict[tuple[int, int], FrameCodec] = {}

    def send(self, msg: MAVMessage, identity: tuple[int, int]) -> None:
        self.send_many([msg], identity)

    def send_many(self, msgs: list[MAVMessage], identity: tuple[int, int]) -> None:
        codec = self._tx.get(identity)
        if codec is None:
            codec = self._tx[identity] = FrameCodec(*identity)
        self.to_autopilot.append(b"".join(codec.encode(m) for m in msgs))

    def receive(self) -> list[MAVMessage]:
        data, self.from_autopilot = self.from_autopilot, []
        out: list[MAVMessage] = []
        for datagram in data:
            out.extend(m for m in self._rx.feed(datagram, datagram=True) if m.get_type() != "BAD_DATA")
        return out

    def close(self) -> None:
        pass


@dataclass
class Periodic:
    """A task run every ``period_s`` of simulated time while ``enabled``."""

    period_s: float
    run: Callable[[float], None]
    enabled: bool = True
    next_t_s: float = 0.0


@dataclass
class Wire:
    """Both channels, the clock, every arrival and the periodic senders."""

    channels: dict[str, Channel | MemoryChannel]
    stepper: Callable[[], None] | None = None   # an autopilot in this process: one step per pump
    wall_limit_s: float = 20.0           # no message for this long (wall): AutopilotGone
    now_s: float = 0.0
    started: bool = False
    clock_started: bool = False
    arrivals: list[Arrival] = field(default_factory=list)
    tasks: list[Periodic] = field(default_factory=list)
    listeners: list[Callable[[Arrival], None]] = field(default_factory=list)

    def pump(self, block_s: float = 0.002) -> None:
        if self.stepper is not None:
            self.stepper()
            ready = list(self.channels.values())
        else:
            socks = {c.sock: c for c in self.channels.values() if isinstance(c, Channel)}
            readable, _, _ = select.select(list(socks), [], [], block_s)
            ready = [socks[s] for s in readable]
        for ch in self.channels.values():
            if ch not in ready:
                continue
            for msg in ch.receive():
                src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
                boot_ms = getattr(msg, "time_boot_ms", None)
                if src == AUTOPILOT and isinstance(boot_ms, int) and boot_ms > 0:
                    self.now_s = max(self.now_s, boot_ms / 1000.0)
                    if not self.clock_started:
                        self.clock_started = True
                        for early in self.arrivals:   # the boot messages before the first stamp
                            early.t_s = self.now_s
                if src == AUTOPILOT:
                    self.started = True
                arrival = Arrival(self.now_s, ch.name, msg, not self.clock_started)
                self.arrivals.append(arrival)
                for listener in self.listeners:
                    listener(arrival)
        if self.started:
            for task in self.tasks:
                if task.enabled and self.now_s + 1e-9 >= task.next_t_s:
                    task.next_t_s = max(task.next_t_s + task.period_s, self.now_s)
                    task.run(self.now_s)

    def run_until(self, done: Callable[[], bool], until_s: float | None = None) -> bool:
        """Pump until ``done()`` (True) or the simulated clock reaches ``until_s`` (False)."""
        last_count = len(self.arrivals)
        last_wall = time.monotonic()
        while True:
            if done():
                return True
            if until_s is not None and self.now_s >= until_s:
                return False
            self.pump()
            if len(self.arrivals) != last_count:
                last_count, last_wall = len(self.arrivals), time.monotonic()
            elif time.monotonic() - last_wall > self.wall_limit_s:
                raise AutopilotGone(f"nothing from the autopilot for {self.wall_limit_s:.0f} s (wall)")

    def wait(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass."""
        self.run_until(lambda: False, self.now_s + seconds)

    def wait_for(self, match: Callable[[Arrival], bool], timeout_s: float) -> Arrival | None:
        """The first arrival from now on that matches, or None after ``timeout_s`` simulated."""
        scanned = len(self.arrivals)
        found: list[Arrival] = []

        def seen() -> bool:
            nonlocal scanned
            for a in self.arrivals[scanned:]:
                if match(a):
                    found.append(a)
                    return True
            scanned = len(self.arrivals)
            return False
        self.run_until(seen, self.now_s + timeout_s)
        return found[0] if found else None

    def since(self, index: int) -> list[Arrival]:
        return self.arrivals[index:]

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()
