"""The SITL's asyncio shell: simulated clock, links, trajectory and statistics.

Simulated time advances in fixed physics steps (default 50 Hz) and is paced against the wall
clock at ``speedup`` times real time. Messages are routed between the links as ArduPilot's
``libraries/GCS_MAVLink/MAVLink_routing.cpp`` does (see :meth:`Server._route`), and with signing
each link accepts unsigned frames as ``GCS_Signing.cpp`` does: RADIO and RADIO_STATUS
everywhere, everything on the TCP server's connections (the SITL's SERIAL0, ArduPilot's
channel 0, which it trusts as its USB port). All timestamps the vehicle sends (time_boot_ms, Unix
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
from sitl.telemetry import SimEpoch, unix_usec

MAX_STEPS_PER_WAKE = 10   # then let I/O run even when behind (0.2 s simulated at 50 Hz)
MAX_ROUTES = 20           # MAVLINK_MAX_ROUTES
RADIO_IDS = (mavlink.MAVLINK_MSG_ID_RADIO, mavlink.MAVLINK_MSG_ID_RADIO_STATUS)
UNSIGNED_OK = frozenset(RADIO_IDS)                      # GCS_Signing.cpp accept_list
UNSIGNED_OK_CHANNEL0 = frozenset(mavlink.mavlink_map)   # channel 0: everything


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


TRAJ_FLUSH_S = 0.5   # simulated seconds between flushes of the trajectory file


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
        self._traj_flushed_s = 0.0
        self.sim_before_reboot_s = 0.0   # simulated seconds run before the last reboot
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
        self._routes: list[tuple[int, int, int]] = []   # (system, component, link), in the order learned
        self._active: set[int] = set()                  # links a MAVLink message came in on
        self._early: list[tuple[Link, MAVMessage, bytes]] = []   # before "ArduPilot Ready"

    # --- links ---------------------------------------------------------------------------------

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def _opened(self, link: Link) -> None:
        if self.signing_key is not None:  # each channel signs with its own link id, as ArduPilot does
            allowed = UNSIGNED_OK_CHANNEL0 if isinstance(link, TcpLink) else UNSIGNED_OK
            link.codec = FrameCodec(self.ap.system_id, 1,
                                    Signing(self.signing_key, link.id % 256, allow_unsigned=allowed))
        self.links[link.id] = link
        self.ap.link_opened(link.id)

    def attach(self, link: Link) -> None:
        """A link opened by the caller (an in-process client, see sitl/rigs/lockstep.py)."""
        self._opened(link)

    def _lost(self, link: Link) -> None:
        self.links.pop(link.id, None)
        self._closed_links.append(link)
        self._active.discard(link.id)
        self._routes = [r for r in self._routes if r[2] != link.id]
        self.ap.link_closed(link.id)

    def receive(self, link: Link, data: bytes) -> None:
        """Bytes from a client: parse, log, route, hand to the autopilot, send its replies."""
        for msg in link.codec.feed(data, datagram=link.datagram):
            raw = bytes(msg.get_msgbuf())
            tlog = self._tlog
            if tlog is not None:
                tlog.write(raw)
            if not self.ap.ready:
                self._early.append((link, msg, raw))   # read once the main loop runs, as ArduPilot does
                continue
            self._deliver(link, msg, raw)
        self.flush()

    def _deliver(self, link: Link, msg: MAVMessage, raw: bytes) -> None:
        local = self._route(link, msg, raw)
        if local is not None:
            self.ap.handle(link.id, msg, local)

    def _forward(self, lid: int, raw: bytes) -> None:
        other = self.links.get(lid)
        if other is not None and lid != 0:   # link 0 is the tlog, which has it already
            other.write(raw)
            self.stats.forwarded += 1

    def _route(self, link: Link, msg: MAVMessage, raw: bytes) -> bool | None:
        """``MAVLink_routing::check_and_forward``: forward ``msg`` and say whether the autopilot
        should process it (None: not even that, it is our own frame looping back).

        Routes (system, component, link) are learned from every sender. HEARTBEAT goes to every
        other link that has ever sent us a MAVLink message, except links where that sender is
        known; RADIO and RADIO_STATUS are never forwarded; any other broadcast goes only to
        links where some route was learned; a targeted message to the links where its target
        was heard, and is processed here only if it is for us or its target is nowhere known."""
        me = self.ap.system_id
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if (src_sys, src_comp) == (me, 1):
            return None
        msg_id = msg.get_msgId()
        if msg_id not in RADIO_IDS:
            self._active.add(link.id)
        if (src_sys != 0 and not (src_sys == me and src_comp == 0)
                and (src_sys, src_comp, link.id) not in self._routes and len(self._routes) < MAX_ROUTES):
            self._routes.append((src_sys, src_comp, link.id))
        if msg_id in RADIO_IDS:
            return True
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            known = {lid for s, c, lid in self._routes if (s, c) == (src_sys, src_comp)}
            for lid in sorted(self._active - known - {link.id}):
                self._forward(lid, raw)
            return True
        target_sys = int(getattr(msg, "target_system", -1))
        target_comp = int(getattr(msg, "target_component", -1))
        broadcast_sys = target_sys in (0, -1)
        broadcast_comp = target_comp in (0, -1)
        match_sys = broadcast_sys or target_sys == me
        local = match_sys and (broadcast_comp or target_comp == 1)
        if local and not broadcast_sys and not broadcast_comp:
            return True
        sent: set[int] = set()
        for s, c, lid in self._routes:
            if lid == link.id or lid in sent:
                continue
            if broadcast_sys or (target_sys == s and (broadcast_comp or target_comp == c or not match_sys)):
                self._forward(lid, raw)
                sent.add(lid)
        return local or (not sent and match_sys) or broadcast_sys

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
            # time since boot starts again; the run's pace and Unix time (SYSTEM_TIME, the tlog's
            # stamps) go on from where they were
            before_s = self.ap.t_s
            self.ap.reboot()
            self.sim_before_reboot_s += before_s
            SimEpoch.unix_s += before_s
            self._routes.clear()
            self._active.clear()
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
            link.open(loop)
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
            if self._traj_file is not None and not 0.0 <= self.ap.t_s - self._traj_flushed_s < TRAJ_FLUSH_S:
                self._traj_file.flush()   # a reader of the file while it runs is at most this far behind
                self._traj_flushed_s = self.ap.t_s

    def sim_step(self) -> None:
        ap = self.ap
        ap.step(self.dt)
        if ap.ready and self._early:
            early, self._early = self._early, []
            for link, msg, raw in early:
                if link.id in self.links:
                    self._deliver(link, msg, raw)
        self.stats.steps += 1
        self._write_traj(ap.collided_this_step)
        for link in list(self.links.values()):
            for msg in ap.stream(link.id):
                self.send(link, msg)
        self.flush()

    @property
    def run_s(self) -> float:
        """Simulated seconds since the run began, across reboots (the autopilot's clock restarts)."""
        return self.sim_before_reboot_s + self.ap.t_s

    async def run(self, duration_s: float | None = None) -> RunStats:
        SimEpoch.unix_s = time.time()
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        while not self.stop_event.is_set():
            if duration_s is not None and self.run_s >= duration_s - 1e-9:
                break
            target = (time.monotonic() - wall0) * self.speedup
            steps = 0
            while self.run_s + self.dt <= target + 1e-9 and steps < MAX_STEPS_PER_WAKE:
                self.sim_step()
                steps += 1
            delay = wall0 + (self.run_s + self.dt) / self.speedup - time.monotonic()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self.stop_event.wait(), timeout=delay)
            else:
                await asyncio.sleep(0)
        st = self.stats
        st.wall_s = time.monotonic() - wall0
        st.sim_s = self.run_s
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
