"""The UDP transport's kernel receive stamps and batched reads (rover_iba.link.stamps): a
datagram that waited in the socket while the service was not scheduled is known to be as old
as it is, and a backlog is taken in at one readable event."""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import time
from typing import Any

import pytest

from rover_iba.clock import Clock
from rover_iba.errors import LinkError
from rover_iba.link import transport
from rover_iba.link.endpoint import parse_endpoint
from rover_iba.link.stamps import SO_TIMESTAMPNS, kernel_stamp, stamped_recv, stamped_socket
from rover_iba.link.transport import UdpTransport
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec
from sitl.ports import free_udp_port

BLOCKED_S = 0.3
SETTLE_S = 0.3   # Linux switches receive stamping on lazily (a deferred static key) once the first
                 # socket on the machine asks; a datagram before that is stamped when it is read


def _sender() -> socket.socket:
    return socket.socket(socket.AF_INET, socket.SOCK_DGRAM)


def test_a_datagram_is_stamped_when_it_arrived_not_when_it_was_read() -> None:
    rx = stamped_socket(("127.0.0.1", 0), blocking=True)
    tx = _sender()
    try:
        time.sleep(SETTLE_S)
        sent = time.monotonic()           # before the send: the datagram cannot arrive earlier
        tx.sendto(b"x", rx.getsockname())
        time.sleep(BLOCKED_S)             # the reader is busy elsewhere
        data, _addr, arrival = stamped_recv(rx)
        read = time.monotonic()
        assert data == b"x"
        # however loaded the machine, the read came at least BLOCKED_S after the send, and the
        # stamp is the arrival: not after the read, not (beyond clock granularity) before the send
        assert read - arrival >= BLOCKED_S - 0.01, (read, arrival)
        assert arrival <= read and arrival >= sent - 0.05
    finally:
        rx.close()
        tx.close()


def test_no_stamp_in_the_ancillary_data_is_none() -> None:
    assert kernel_stamp([]) is None
    assert kernel_stamp([(socket.SOL_SOCKET, 1, b"\0" * 16)]) is None
    assert kernel_stamp([(socket.SOL_SOCKET, SO_TIMESTAMPNS, b"\0" * 4)]) is None


def test_both_timespec_widths_are_read() -> None:
    """64-bit userlands send two 64-bit fields, 32-bit ones (Raspberry Pi OS armhf) two 32-bit."""
    assert kernel_stamp([(socket.SOL_SOCKET, SO_TIMESTAMPNS, struct.pack("qq", 1_700_000_000, 250_000_000))]) \
        == 1_700_000_000.25
    assert kernel_stamp([(socket.SOL_SOCKET, SO_TIMESTAMPNS, struct.pack("ii", 1_700_000_000, 500_000_000))]) \
        == 1_700_000_000.5


def test_each_datagram_comes_back_whole_and_alone_from_the_reused_buffer() -> None:
    """One buffer serves every read: a short datagram after a long one is only itself, the
    largest IPv4 UDP payload fits, and what a read returned does not change with later reads."""
    rx = stamped_socket(("127.0.0.1", 0), blocking=True)
    tx = _sender()
    try:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sizes = [65507, 3, 280, 0, 17]
        sent = [bytes((i * 7 + n) % 256 for i in range(n)) for n in sizes]
        for d in sent:
            tx.sendto(d, rx.getsockname())
        got = [stamped_recv(rx)[0] for _ in sent]
        assert got == sent
        assert all(type(g) is bytes for g in got)
    finally:
        rx.close()
        tx.close()


def test_a_stepped_realtime_clock_dates_a_datagram_by_its_read(monkeypatch: pytest.MonkeyPatch) -> None:
    """An NTP step between the stamp and the read is not a wait: the read time stands in."""
    rx = stamped_socket(("127.0.0.1", 0), blocking=True)
    tx = _sender()
    try:
        real = time.time
        monkeypatch.setattr(time, "time", lambda: real() + 3600.0)
        tx.sendto(b"x", rx.getsockname())
        _data, _addr, arrival = stamped_recv(rx)
        assert 0.0 <= time.monotonic() - arrival < 1.0
    finally:
        rx.close()
        tx.close()


def test_arrivals_never_go_backwards(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two clocks read a moment apart can put a later datagram's arrival before an earlier one's;
    a socket is first in, first out, so the transport keeps them in order."""
    async def go() -> None:
        port = free_udp_port()
        t = UdpTransport(parse_endpoint(f"udpin:127.0.0.1:{port}", "--connect"))
        fake = iter([100.0, 99.9, 100.2, 100.1])
        monkeypatch.setattr(transport, "stamped_recv",
                            lambda sock: (*stamped_recv(sock)[:2], next(fake)))
        await t.open()
        tx = _sender()
        try:
            for i in range(4):
                tx.sendto(bytes([i]), ("127.0.0.1", port))
            arrivals = []
            for _ in range(4):
                await asyncio.wait_for(t.recv(), 5.0)
                arrivals.append(t.arrival_s)
            assert arrivals == [100.0, 100.0, 100.2, 100.2]
        finally:
            tx.close()
            t.close()
    asyncio.run(go())


def test_the_transport_reads_a_backlog_at_once_with_each_datagrams_arrival() -> None:
    async def go() -> None:
        port = free_udp_port()
        t = UdpTransport(parse_endpoint(f"udpin:127.0.0.1:{port}", "--connect"))
        await t.open()
        tx = _sender()
        try:
            time.sleep(SETTLE_S)
            for i in range(40):
                tx.sendto(bytes([i]), ("127.0.0.1", port))
            time.sleep(BLOCKED_S)          # the loop is blocked: nothing is read meanwhile
            first = await asyncio.wait_for(t.recv(), 5.0)
            assert first == bytes([0]) and t.arrival_s is not None
            assert time.monotonic() - t.arrival_s >= BLOCKED_S - 0.01
            assert t.pending() == 39       # the rest came in with the same readable event
            got = [await t.recv() for _ in range(39)]
            assert got == [bytes([i]) for i in range(1, 40)]
            assert t.last_source is not None and t.last_source[0] == "127.0.0.1"
        finally:
            tx.close()
            t.close()
    asyncio.run(go())


def test_a_pose_that_waited_in_the_socket_is_as_old_as_it_waited() -> None:
    """The service's staleness gate and the setpoint lifetime rule read these ages: a starved
    service must not take a queued pose for news."""
    async def go() -> None:
        port = free_udp_port()
        v = Vehicle(UdpTransport(parse_endpoint(f"udpin:127.0.0.1:{port}", "--connect")), Clock(10.0))
        await v.start()
        tx = _sender()
        codec = FrameCodec(1, 1)
        try:
            time.sleep(SETTLE_S)
            for msg in (M.MAVLink_heartbeat_message(10, 3, 1 | 128, 15, 4, 3),
                        M.MAVLink_local_position_ned_message(0, 1.0, 2.0, 0, 0, 0, 0),
                        M.MAVLink_attitude_message(0, 0, 0, 0.5, 0, 0, 0)):
                tx.sendto(codec.encode(msg), ("127.0.0.1", port))
            time.sleep(BLOCKED_S)          # the service is not scheduled
            assert await v.wait_autopilot(5.0) == (1, 1)
            for _ in range(100):
                if v.pose(v.clock.now())[0] is not None:
                    break
                await asyncio.sleep(0.01)
            pose, age = v.pose(v.clock.now())
            assert pose is not None and (pose.x_m, pose.y_m) == (1.0, 2.0)
            assert math.isfinite(age) and age >= 10.0 * (BLOCKED_S - 0.01)   # clock seconds at x10
        finally:
            tx.close()
            await v.close()
    asyncio.run(go())


def _has_ipv6_loopback() -> bool:
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost",
                                  pytest.param("::1", marks=pytest.mark.skipif(
                                      not _has_ipv6_loopback(), reason="no IPv6 loopback here"))])
def test_udpout_reaches_its_peer_and_looks_it_up_once(host: str) -> None:
    """``udpout`` to an IPv4 or IPv6 peer or a name: the socket's family follows the peer, and
    the name is resolved when the link opens, never per send (a lookup can block the loop)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as peer:
        peer.bind(("::1" if family == socket.AF_INET6 else "127.0.0.1", 0))
        peer.settimeout(5.0)

        async def go() -> None:
            where = f"[{host}]" if ":" in host else host
            t = UdpTransport(parse_endpoint(f"udpout:{where}:{peer.getsockname()[1]}", "--connect"))
            await t.open()
            try:
                assert t.peer is not None and t.peer[0] in ("127.0.0.1", "::1")   # numeric: no lookup per send
                assert len(t.peer) == (4 if family == socket.AF_INET6 else 2)   # IPv6 keeps flow info and scope
                for i in range(3):
                    t.send(bytes([i]))
                assert t.dropped_sends == 0
            finally:
                t.close()
        asyncio.run(go())
        assert [peer.recv(16) for _ in range(3)] == [b"\x00", b"\x01", b"\x02"]


def test_a_name_not_resolving_yet_is_asked_again_then_gives_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """At boot a resolver may not answer yet: the lookup is tried again (bounded), and a name
    that never resolves ends in a LinkError naming it, not a hang."""
    real = socket.getaddrinfo
    tries: list[str] = []

    def flaky(host: str, port: int, *a: Any, **kw: Any) -> Any:
        tries.append(host)
        if host == "rover.local" and len(tries) == 1:
            raise socket.gaierror(socket.EAI_AGAIN, "Temporary failure in name resolution")
        if host == "never.local":
            raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")
        return real("127.0.0.1", port, *a, **kw)

    async def go() -> None:
        monkeypatch.setattr(socket, "getaddrinfo", flaky)
        monkeypatch.setattr(asyncio, "sleep", _no_sleep)
        t = UdpTransport(parse_endpoint("udpout:rover.local:14550", "--connect"))
        await t.open()
        assert tries == ["rover.local", "rover.local"] and t.peer == ("127.0.0.1", 14550)
        t.close()
        monkeypatch.setattr(transport, "RESOLVE_WAIT_S", 0.5)
        bad = UdpTransport(parse_endpoint("udpout:never.local:14550", "--connect"))
        with pytest.raises(LinkError, match=r"cannot resolve never\.local: .*not known"):
            await bad.open()
    asyncio.run(go())


_real_sleep = asyncio.sleep


async def _no_sleep(_s: float) -> None:
    await _real_sleep(0)


def test_a_slow_lookup_is_waited_for_not_asked_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """getaddrinfo has no timeout: a lookup that is slow to answer is waited for (and the wait
    logged), never abandoned for a second one that would hold another thread."""
    real = socket.getaddrinfo
    tries: list[str] = []

    def slow(host: str, port: int, *a: Any, **kw: Any) -> Any:
        tries.append(host)
        time.sleep(0.35)
        return real("127.0.0.1", port, *a, **kw)

    async def go() -> None:
        monkeypatch.setattr(socket, "getaddrinfo", slow)
        monkeypatch.setattr(transport, "RESOLVE_TRY_S", 0.1)
        t = UdpTransport(parse_endpoint("udpout:slow.local:14550", "--connect"))
        await t.open()
        assert tries == ["slow.local"] and t.peer == ("127.0.0.1", 14550)
        t.close()
    asyncio.run(go())


def test_drain_takes_in_what_the_socket_holds_without_the_loop_turning(monkeypatch: pytest.MonkeyPatch) -> None:
    """Vehicle.drain, which the control tick calls first, reads the socket itself (a backlog of
    more than one read: UDP_BATCH made 16 here, as the kernel's default buffer holds only a few
    hundred datagrams) and applies every frame in order: the last heartbeat's mode is the
    vehicle's when it returns, though the event loop never ran its reader in between."""
    monkeypatch.setattr(transport, "UDP_BATCH", 16)

    async def go() -> None:
        port = free_udp_port()
        link = UdpTransport(parse_endpoint(f"udpin:127.0.0.1:{port}", "--connect"))
        v = Vehicle(link, Clock())
        await v.start()
        tx = _sender()
        codec = FrameCodec(1, 1)
        try:
            poses = 16 * 3 + 3
            frames = [M.MAVLink_heartbeat_message(10, 3, 1 | 128, 15, 4, 3)]    # GUIDED, then poses
            frames += [M.MAVLink_local_position_ned_message(k, float(k), 0, 0, 0, 0, 0) for k in range(poses)]
            frames += [M.MAVLink_attitude_message(0, 0, 0, 0.0, 0, 0, 0),
                       M.MAVLink_heartbeat_message(10, 3, 1 | 128, 0, 4, 3)]    # and the pilot's MANUAL
            for msg in frames:
                tx.sendto(codec.encode(msg), ("127.0.0.1", port))
            time.sleep(0.05)                     # all in the socket; the loop has not turned
            assert v.mode is None
            assert v.drain() == len(frames)
            # in order: the last pose is the newest one, the last heartbeat's mode is the mode
            pose, _age = v.pose(v.clock.now())
            assert pose is not None and pose.x_m == float(poses - 1)
            assert v.mode == 0 and v.target == (1, 1)
            # each datagram's sender went with it: the link answers the autopilot's address
            assert link.peer == ("127.0.0.1", tx.getsockname()[1])
            assert v.drain() == 0                # nothing left, and nothing taken twice
        finally:
            tx.close()
            await v.close()
    asyncio.run(go())
