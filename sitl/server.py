"""The SITL's asyncio shell: simulated clock, links, trajectory and statistics.

Simulated time advances in fixed physics steps (default 50 Hz) and is paced against the wall
clock at ``speedup`` times real time. All timestamps the vehicle sends (time_boot_ms, Unix
times, tlog stamps) come from simulated time, so a run at 20x looks to a client exactly like a
real-time run, only faster. If the host cannot keep pace, simulated time falls behind rather
than jumping; the lag is reported as ``drift`` in the statistics.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import struct
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TextIO

from rover_iba.mavlink.dialect import MAVMessage, mavlink
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.mavlink.signing import Signing
from sitl.autopilot import Autopilot
from sitl.links import Link, PtyLink, TcpLink, TlogLink, UdpLink
from sitl.telemetry import SimEpoch, obstacle_distance, unix_usec

MAX_STEPS_PER_WAKE = 100  # then let I/O run even when behind


@dataclass
class RunStats:
    sim_s: float = 0.0
    wall_s: float = 0.0
    speedup_asked: float = 1.0
    speedup_achieved: float = 0.0
    drift_frac: float = 0.0      # 1 - achieved / asked (positive = simulated time fell behind)
    cpu_s: float = 0.0
    cpu_frac_of_core: float = 0.0
    steps: int = 0
    collisions: int = 0
    guided_timeouts: int = 0
    frames_in: int = 0
    bad_frames: int = 0
    unknown_ids: int = 0
    frames_out: int = 0
    dropped_writes: int = 0
    setpoints_accepted: int = 0
    setpoints_ignored: int = 0
    encode_errors: int = 0
    forwarded: int = 0


class Server:
    def __init__(self, ap: Autopilot, speedup: float = 1.0, physics_hz: float = 50.0,
                 trajectory: Path | None = None, tlog: Path | None = None,
                 signing_key: bytes | None = None) -> None:
        self.ap = ap
        self.signing_key = signing_key   # MAVLink 2 signing on every link, as SIGNING set up in ArduPilot
        self.speedup = speedup
        self.dt = 1.0 / physics_hz
        self.links: dict[int, Link] = {}
        self._next_id = 1
        self._closed_links: list[Link] = []
        self.stats = RunStats(speedup_asked=speedup)
        self._traj_file: TextIO | None = None
        self._traj: csv.writer | None = None  # type: ignore[valid-type]
        if trajectory is not None:
            self._traj_file = open(trajectory, "w", newline="", encoding="utf-8")  # noqa: SIM115
            self._traj = csv.writer(self._traj_file)
            self._traj.writerow(["t_s", "x_m", "y_m", "yaw_rad", "speed_mps", "collided"])
            self._write_traj(False)
        self._tlog_path = tlog
        self.stop_event = asyncio.Event()
        self.tcp_address: tuple[str, int] | None = None
        self.pty_path: str | None = None
        self._servers: list[asyncio.AbstractServer] = []
        self._routes: dict[tuple[int, int], int] = {}  # (system, component) -> link it was heard on

    # --- links ---------------------------------------------------------------------------------

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def _opened(self, link: Link) -> None:
        if self.signing_key is not None:  # each channel signs with its own link id, as ArduPilot does
            link.codec = FrameCodec(self.ap.system_id, 1, Signing(self.signing_key, link.id % 256))
        self.links[link.id] = link
        self.ap.link_opened(link.id)

    def _lost(self, link: Link) -> None:
        self.links.pop(link.id, None)
        self._closed_links.append(link)
        self.ap.link_closed(link.id)

    def receive(self, link: Link, data: bytes) -> None:
        """Bytes from a client: parse, log, route, hand to the autopilot, send its replies."""
        for msg in link.codec.feed(data, datagram=link.datagram):
            raw = bytes(msg.get_msgbuf())
            tlog = self._tlog
            if tlog is not None:
                tlog.write(raw)
            self._route(link, msg, raw)
            self.ap.handle(link.id, msg)
        self.flush()

    def _route(self, link: Link, msg: MAVMessage, raw: bytes) -> None:
        """Forward as ArduPilot's MAVLink_routing does: broadcasts to every other channel, messages
        for another system or component to the channels where it has been heard. So a ground
        station sees the companion's HEARTBEAT and STATUSTEXT, and the other way round."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self._routes[src] = link.id
        target_sys = getattr(msg, "target_system", 0)
        target_comp = getattr(msg, "target_component", 0)
        if target_sys == self.ap.system_id and target_comp in (0, 1):
            return  # for the autopilot itself
        if target_sys == 0:
            dests = set(self.links)
        else:
            dests = {lid for (s, c), lid in self._routes.items()
                     if s == target_sys and (target_comp == 0 or c == target_comp)}
        dests.discard(link.id)
        dests.discard(0)  # the tlog already has it
        for lid in dests:
            other = self.links.get(lid)
            if other is not None:
                other.write(raw)
                self.stats.forwarded += 1

    def send(self, link: Link, msg: MAVMessage, component: int = 1) -> None:
        link.codec.system_id = self.ap.system_id
        try:
            data = link.codec.encode(msg) if component == 1 else link.codec.encode_as(msg, component)
        except (struct.error, ValueError, TypeError, OverflowError):
            self.stats.encode_errors += 1  # a reply built from a hostile value: dropped, counted
            return
        link.write(data)

    def flush(self) -> None:
        outbox, self.ap.outbox = self.ap.outbox, []
        for dest, msg, component in outbox:
            if dest is None:
                for link in list(self.links.values()):
                    self.send(link, msg, component)
            elif dest in self.links:
                self.send(self.links[dest], msg, component)
        if self.ap.reboot_pending:
            self.ap.reboot_pending = False
            self.ap.reboot()
            for link in self.links.values():
                self.ap.link_opened(link.id)
            self.flush()

    @property
    def _tlog(self) -> Link | None:
        return self.links.get(0)

    async def open(self, host: str, tcp_port: int | None, outs: list[tuple[str, int]], pty: bool) -> None:
        loop = asyncio.get_running_loop()
        if self._tlog_path is not None:
            self._opened(TlogLink(0, self.ap.system_id, str(self._tlog_path), lambda: unix_usec(self.ap)))
        if tcp_port is not None:
            server = await loop.create_server(
                lambda: TcpLink(self._new_id(), self.ap.system_id, self.receive, self._opened, self._lost),
                host, tcp_port, reuse_address=True)
            self._servers.append(server)
            sock = server.sockets[0].getsockname()
            self.tcp_address = (str(sock[0]), int(sock[1]))
        for address in outs:
            link_id = self._new_id()
            link = UdpLink(link_id, self.ap.system_id, address, self.receive)
            await loop.create_datagram_endpoint(lambda link=link: link, local_addr=(address[0], 0))  # type: ignore[misc]
            self._opened(link)
        if pty:
            terminal = PtyLink(self._new_id(), self.ap.system_id, self.receive, loop)
            self.pty_path = terminal.path
            self._opened(terminal)

    # --- the clock -----------------------------------------------------------------------------

    def _write_traj(self, collided: bool) -> None:
        if self._traj is not None:
            s = self.ap.state
            self._traj.writerow([f"{self.ap.t_s:.3f}", f"{s.pose.x_m:.4f}", f"{s.pose.y_m:.4f}",
                                 f"{s.pose.yaw_rad:.5f}", f"{s.speed_mps:.4f}", int(collided)])

    def sim_step(self) -> None:
        ap = self.ap
        ap.step(self.dt)
        self.stats.steps += 1
        self._write_traj(ap.collided_this_step)
        for link in list(self.links.values()):
            for msg in ap.stream(link.id):
                self.send(link, msg)
        if ap.lidar_due:
            msg = obstacle_distance(ap)
            if msg is not None:
                ap.outbox.append((None, msg, mavlink.MAV_COMP_ID_PERIPHERAL))
        self.flush()

    async def run(self, duration_s: float | None = None) -> RunStats:
        SimEpoch.unix_s = time.time()
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        while not self.stop_event.is_set():
            if duration_s is not None and self.ap.t_s >= duration_s - 1e-9:
                break
            target = (time.monotonic() - wall0) * self.speedup
            steps = 0
            while self.ap.t_s + self.dt <= target + 1e-9 and steps < MAX_STEPS_PER_WAKE:
                self.sim_step()
                steps += 1
            delay = wall0 + (self.ap.t_s + self.dt) / self.speedup - time.monotonic()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self.stop_event.wait(), timeout=delay)
            else:
                await asyncio.sleep(0)
        st = self.stats
        st.wall_s = time.monotonic() - wall0
        st.sim_s = self.ap.t_s
        st.cpu_s = time.process_time() - cpu0
        st.cpu_frac_of_core = st.cpu_s / st.wall_s if st.wall_s > 0 else 0.0
        st.speedup_achieved = st.sim_s / st.wall_s if st.wall_s > 0 else 0.0
        st.drift_frac = 1.0 - st.speedup_achieved / self.speedup if self.speedup > 0 else 0.0
        return st

    def close(self) -> RunStats:
        for server in self._servers:
            server.close()
        everything = list(self.links.values()) + self._closed_links
        for link in everything:
            self.stats.frames_in += link.codec.counters.received
            self.stats.bad_frames += link.codec.counters.bad_frames
            self.stats.unknown_ids += link.codec.counters.unknown_ids
            self.stats.frames_out += link.codec.counters.sent
            self.stats.dropped_writes += link.dropped_writes
        for link in list(self.links.values()):
            link.close()
        c = self.ap.counters
        self.stats.collisions = c.collisions
        self.stats.guided_timeouts = c.guided_timeouts
        self.stats.setpoints_accepted = c.setpoints_accepted
        self.stats.setpoints_ignored = c.setpoints_ignored
        if self._traj_file is not None:
            self._traj_file.close()
            self._traj_file = None
        return self.stats

    def stats_json(self) -> str:
        return json.dumps(asdict(self.stats), sort_keys=True)
