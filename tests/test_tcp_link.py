"""The TCP transport on its own non-blocking socket: the control tick's drain reads it there and
then, sends wait in order in a bounded write buffer when the kernel will not take them, whole
frames are dropped beyond it, and a far end that closes closes the link. Loopback only."""

from __future__ import annotations

import asyncio
import socket
import time

from rover_iba.clock import Clock
from rover_iba.link import transport
from rover_iba.link.endpoint import parse_endpoint
from rover_iba.link.transport import TcpTransport
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec

SMALL_BUFFER = 4096   # both kernel buffers this small: the link's own write buffer fills


async def _read_all(far: socket.socket, want: int, rx: FrameCodec) -> list[int]:
    """The param1 of every COMMAND_LONG the far end gets, until ``want`` or 5 s of nothing new."""
    far.setblocking(False)
    got: list[int] = []
    idle = 0
    while len(got) < want and idle < 500:
        try:
            chunk = far.recv(1 << 16)
        except BlockingIOError:
            idle += 1
            await asyncio.sleep(0.01)
            continue
        if not chunk:
            break
        idle = 0
        got += [int(m.param1) for m in rx.feed(chunk) if m.get_type() == "COMMAND_LONG"]
    return got


def _command(k: int) -> M.MAVLink_command_long_message:
    return M.MAVLink_command_long_message(1, 1, 511, 0, float(k), 0, 0, 0, 0, 0, 0)


def test_tcp_drain_reads_the_socket_and_sends_queue_in_order_within_their_bound() -> None:
    async def go() -> None:
        with socket.socket() as server:
            server.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SMALL_BUFFER)   # the accepted socket's
            server.bind(("127.0.0.1", 0))
            server.listen(1)
            link = TcpTransport(parse_endpoint(f"tcp:127.0.0.1:{server.getsockname()[1]}", "--connect"))
            v = Vehicle(link, Clock())
            await v.start()
            far, _ = server.accept()
            try:
                codec = FrameCodec(1, 1)
                far.sendall(codec.encode(M.MAVLink_heartbeat_message(10, 3, 1 | 128, 15, 4, 3)))
                far.sendall(b"".join(codec.encode(M.MAVLink_local_position_ned_message(k, float(k), 0, 0, 0, 0, 0))
                                     for k in range(500)))
                far.sendall(codec.encode(M.MAVLink_attitude_message(0, 0, 0, 0.0, 0, 0, 0)))
                far.sendall(codec.encode(M.MAVLink_heartbeat_message(10, 3, 1 | 128, 0, 4, 3)))
                time.sleep(0.05)                   # in the kernel; the loop has not turned
                assert v.mode is None
                assert v.drain() >= 1
                pose, _age = v.pose(v.clock.now())
                assert v.mode == 0 and pose is not None and pose.x_m == 499.0   # all of it, in order

                sock = link._sock
                assert sock is not None
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SMALL_BUFFER)
                rx = FrameCodec(1, 191)
                n = 5000                           # ~220 kB: far more than the kernel holds
                for k in range(n):
                    v.send(_command(k))
                assert len(link._out) > 0          # the kernel took part; the rest waits in order
                got = await _read_all(far, n, rx)
                assert got == list(range(n)) and link.dropped_sends == 0

                big = 30_000                       # ~1.3 MB at once, with no loop turn: past the 1 MiB bound
                for k in range(big):
                    v.send(_command(n + k))
                assert len(link._out) <= transport.TCP_BUFFER and link.dropped_sends > 0
                got = await _read_all(far, big - link.dropped_sends, rx)
                # whole frames only: what came is the first of them, in order, and with what was
                # dropped it is all of them
                assert got == list(range(n, n + len(got))) and len(got) + link.dropped_sends == big
            finally:
                far.close()
                for _ in range(300):               # the far end closed: so does the link
                    if v.closed:
                        break
                    await asyncio.sleep(0.01)
                closed_by_far = v.closed
                await v.close()
            assert closed_by_far
    asyncio.run(go())
