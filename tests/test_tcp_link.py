"""The TCP transport on its own non-blocking socket: the control tick's drain reads it there and
then, a burst of sends reaches the far end whole and in order, and a far end that closes closes
the link. Loopback only, no processes."""

from __future__ import annotations

import asyncio
import socket
import time

from rover_iba.clock import Clock
from rover_iba.link.endpoint import parse_endpoint
from rover_iba.link.transport import TcpTransport
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink.dialect import mavlink as M
from rover_iba.mavlink.framing import FrameCodec


def test_tcp_drain_reads_the_socket_and_a_burst_of_sends_arrives_whole_and_in_order() -> None:
    async def go() -> None:
        with socket.socket() as server:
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
                for k in range(2000):              # more than the kernel takes at once, maybe
                    v.send(M.MAVLink_command_long_message(1, 1, 511, 0, float(k), 0, 0, 0, 0, 0, 0))
                await asyncio.sleep(0.3)
                far.setblocking(False)
                rx = FrameCodec(1, 191)
                order: list[int] = []
                for _ in range(300):               # up to 3 s for them all
                    try:
                        chunk = far.recv(1 << 20)
                    except BlockingIOError:
                        await asyncio.sleep(0.01)
                        continue
                    order += [int(m.param1) for m in rx.feed(chunk) if m.get_type() == "COMMAND_LONG"]
                    if len(order) >= 2000 or not chunk:
                        break
                assert order == list(range(2000)) and link.dropped_sends == 0
            finally:
                far.close()
            for _ in range(100):                   # the far end closed: so does the link
                if v.closed:
                    break
                await asyncio.sleep(0.01)
            assert v.closed
            await v.close()
    asyncio.run(go())
