"""The autopilot as the companion sees it: one reader that dispatches every message, plus commands.

:class:`Vehicle` owns a transport. Its reader task parses every frame (sans-IO
:class:`FrameCodec`) and updates the latest state, and :meth:`Vehicle.drain` does the same at
once for everything the link holds (the control tick calls it first); nothing is ever waited
for with a blocking ``recv_match`` that would drop other messages. It finds the autopilot by its
HEARTBEAT (an autopilot type other than MAV_AUTOPILOT_INVALID, so ground stations and other
companions are ignored) and from then on takes vehicle state only from that system: pose and mode from the
autopilot component, range messages from any component of the same system (a lidar bridge).
Its own HEARTBEAT goes out at 1 Hz as MAV_TYPE_ONBOARD_CONTROLLER, component 191.

Which autopilot it is (ArduPilot or PX4, ``rover_iba.autopilot``) is decided at that first
HEARTBEAT; from then on modes are asked for, setpoints built and parameters decoded the way that
autopilot wants them. The vehicle itself only keeps what the autopilot reports.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import logging
import math
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass

from rover_iba.autopilot import Autopilot, VehicleStatus, autopilot_for
from rover_iba.clock import Clock
from rover_iba.errors import CommandRejectedError, LinkError
from rover_iba.link.transport import Transport
from rover_iba.mavlink.codec import pose_from_local_position_ned
from rover_iba.mavlink.dialect import MAVMessage, mavlink
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.mavlink.signing import Signing
from rover_iba.range_picture import RangePicture, RangeSnapshot
from rover_iba.types import Pose2D, VelocityCommand

log = logging.getLogger("rover_iba.vehicle")
DRAIN_POLLS = 8   # reads of the OS's buffer per drain at most (8 x 256 datagrams for UDP)
M = mavlink
POSE_HISTORY = 128   # poses remembered for pose_near (position and attitude updates)
POSE_NEAR_S = 0.25   # how far from a remembered pose pose_near still answers
NOT_AUTOPILOTS = {M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_TYPE_GIMBAL, M.MAV_TYPE_CAMERA,
                  M.MAV_TYPE_ADSB, M.MAV_TYPE_ANTENNA_TRACKER}
RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED"}


@dataclass(frozen=True)
class Waypoint:
    seq: int
    lat_deg: float
    lon_deg: float


MISSION_QUEUE = 64  # mission replies kept; a download asks one at a time


class Vehicle:
    def __init__(self, transport: Transport, clock: Clock, system_id: int = 1,
                 component_id: int = M.MAV_COMP_ID_ONBOARD_COMPUTER, range_max_age_s: float = 0.5,
                 on_statustext: Callable[[int, str], None] | None = None, signing: Signing | None = None,
                 range_components: frozenset[int] = frozenset(), autopilot_system: int | None = 1,
                 autopilot: str = "auto") -> None:
        self.transport = transport
        self.clock = clock
        self.codec = FrameCodec(system_id, component_id, signing)
        self.component_id = component_id
        self.ranges = RangePicture(range_max_age_s)
        self.on_statustext = on_statustext
        self.target: tuple[int, int] | None = None   # the autopilot (system, component)
        self.autopilot_system = autopilot_system     # who the user says it is; None: the first heard
        self.autopilots: dict[int, tuple[int, int]] = {}   # every autopilot HEARTBEAT heard: system -> (comp, type)
        self.autopilot_named = autopilot             # "auto", "ardupilot" or "px4" (--autopilot)
        self.autopilot: Autopilot | None = None      # decided at the first HEARTBEAT of the target
        self.autopilot_error: str | None = None      # the HEARTBEAT contradicted --autopilot
        self.mode: int | None = None
        self.armed = False
        self.system_status: int | None = None
        self.ekf_flags: int | None = None            # EKF_STATUS_REPORT (ArduPilot)
        self.estimator_flags: int | None = None      # ESTIMATOR_STATUS (PX4)
        self.sensors_health: int | None = None       # SYS_STATUS.onboard_control_sensors_health
        self.origin: tuple[float, float] | None = None
        self.home: tuple[float, float] | None = None
        self.yaw_rad: float | None = None
        self.yaw_t_s = -math.inf
        self._local: MAVMessage | None = None
        self._local_t_s = -math.inf
        self._poses: deque[tuple[float, Pose2D]] = deque(maxlen=POSE_HISTORY)   # (arrival, pose)
        self.pose_boot_ms: int | None = None   # the autopilot's time_boot_ms of the latest pose
        self.poses_heard = 0
        self.latest_boot_ms = 0                # the newest autopilot time seen in pose or attitude
        self.last_heard_t_s = -math.inf
        self.dropped: Counter[str] = Counter()
        self._acks: dict[int, asyncio.Future[int]] = {}
        self._params: dict[str, asyncio.Future[tuple[float, int]]] = {}
        self._mission: asyncio.Queue[MAVMessage] = asyncio.Queue(maxsize=MISSION_QUEUE)
        self.outcomes: Counter[str] = Counter()  # every message dispatched: applied, dropped or unused
        self.range_components = range_components  # components whose ranges count; empty: any of the system
        self._found = asyncio.Event()
        self.heartbeat_seen = asyncio.Event()  # set on every autopilot HEARTBEAT
        self.heartbeat_t_s = -math.inf
        self.range_arrived = asyncio.Event()         # set on every accepted range message
        self.range_arrived_perf: float | None = None  # its arrival, perf_counter seconds
        self._tasks: list[asyncio.Task[None]] = []
        self.closed = False

    # --- life cycle -----------------------------------------------------------------------------

    async def start(self) -> None:
        await self.transport.open()
        self._tasks = [asyncio.create_task(self._read(), name="mavlink-reader"),
                       asyncio.create_task(self._heartbeat(), name="mavlink-heartbeat")]

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, LinkError):
                await task
        self.transport.close()
        self.closed = True

    async def _read(self) -> None:
        try:
            while True:
                self._take(await self.transport.recv())
        except LinkError as exc:
            self._closed_by(exc)

    def drain(self) -> int:
        """Apply, now, everything the link already holds (the socket's or serial port's buffer
        included); the count of chunks. The control tick calls this first: a tick released late
        (a loaded machine) runs before the loop's reader at each turn, and without this it acted
        on frames two turns old, a pilot's MANUAL included (three setpoints after it on
        ArduPilot's SITL at x10)."""
        taken = 0
        if self.closed:
            return taken
        try:
            for _ in range(DRAIN_POLLS):   # a backlog longer than one read (UDP_BATCH) too
                before = taken
                self.transport.poll()
                while (data := self.transport.recv_nowait()) is not None:
                    self._take(data)
                    taken += 1
                if taken == before:
                    break
        except LinkError as exc:
            self._closed_by(exc)
        return taken

    def _take(self, data: bytes) -> None:
        arrival = self.transport.arrival_s   # UDP: the kernel's stamp, never after the read
        now = self.clock.now() if arrival is None else self.clock.at(arrival)
        from_autopilot = False
        for msg in self.codec.feed(data, datagram=self.transport.datagram):
            from_autopilot |= self._dispatch(msg, now)
        if from_autopilot:
            self.transport.confirm_source()

    def _closed_by(self, exc: LinkError) -> None:
        if not self.closed:
            log.warning("link closed: %s", exc)
        self.closed = True

    async def _heartbeat(self) -> None:
        while True:
            self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                                  0, 0, M.MAV_STATE_ACTIVE, 3))
            await self.clock.sleep(1.0)

    def send(self, msg: MAVMessage) -> None:
        self.transport.send(self.codec.encode(msg))

    # --- incoming -------------------------------------------------------------------------------

    def _drop_total(self) -> int:
        return sum(self.dropped.values()) + sum(self.ranges.dropped.values())

    def _dispatch(self, msg: MAVMessage, now: float) -> bool:
        """Apply one message; True when it came from the autopilot itself. Every message ends in
        exactly one of ``outcomes``: applied, dropped (with its reason in ``dropped`` or
        ``ranges.dropped``) or unused (a kind the service does not read)."""
        before = self._drop_total()
        from_autopilot, used = self._apply(msg, now)
        self.outcomes["dropped" if self._drop_total() > before else "applied" if used else "unused"] += 1
        return from_autopilot

    def _apply(self, msg: MAVMessage, now: float) -> tuple[bool, bool]:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.autopilot_system is not None and src[0] != self.autopilot_system:
            self.dropped["other system"] += 1    # from the first byte: nobody else can be the autopilot
            return False, False
        is_autopilot = (kind == "HEARTBEAT" and msg.autopilot != M.MAV_AUTOPILOT_INVALID
                        and msg.type not in NOT_AUTOPILOTS)
        if is_autopilot and src[0] not in self.autopilots:
            self.autopilots[src[0]] = (src[1], int(msg.type))
        if self.target is None:
            if is_autopilot:
                self.target = src
                self.codec.system_id = src[0]  # a companion shares its autopilot's system id
                choice = autopilot_for(int(msg.autopilot), self.autopilot_named)
                if isinstance(choice, str):
                    self.autopilot_error = choice
                else:
                    self.autopilot = choice
                log.info("autopilot found: system %d component %d (type %d, MAV_AUTOPILOT %d: %s)", src[0], src[1],
                         msg.type, msg.autopilot, self.autopilot.label if self.autopilot else "refused")
                self._found.set()
            else:
                self.dropped["before the autopilot"] += 1
                return False, False
        if src[0] != self.target[0]:
            self.dropped["other system"] += 1
            return False, False
        if kind in ("DISTANCE_SENSOR", "OBSTACLE_DISTANCE"):
            if self.range_components and src[1] not in self.range_components:
                self.dropped["ranges from another component"] += 1
                return False, False
            if kind == "DISTANCE_SENSOR":
                accepted = self.ranges.add_distance_sensor(msg, now)
            else:
                yaw = self.yaw_rad if self.yaw_rad is not None else math.nan
                accepted = self.ranges.add_obstacle_distance(msg, yaw, now)
            if accepted:
                self.range_arrived_perf = time.perf_counter()
                self.range_arrived.set()
            return src == self.target, True
        if src[1] != self.target[1]:
            self.dropped["other component"] += 1  # a camera, gimbal, GCS relay...: not our state
            return False, False
        self.last_heard_t_s = now
        handler = _HANDLERS.get(kind)
        if handler is not None:
            handler(self, msg, now)
        return True, handler is not None

    def _on_heartbeat(self, msg: MAVMessage, now: float) -> None:
        self.mode = int(msg.custom_mode) if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
        self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        self.system_status = int(msg.system_status)
        self.heartbeat_t_s = now
        self.heartbeat_seen.set()

    def _on_local(self, msg: MAVMessage, now: float) -> None:
        if pose_from_local_position_ned(msg, 0.0) is None:
            self.dropped["local_position_ned: non-finite"] += 1
            return
        self._local, self._local_t_s = msg, now
        self._remember_pose(now)
        self.poses_heard += 1
        self.pose_boot_ms = int(msg.time_boot_ms)
        self._note_boot_ms(self.pose_boot_ms)

    def _on_attitude(self, msg: MAVMessage, now: float) -> None:
        if not math.isfinite(msg.yaw):
            self.dropped["attitude: non-finite"] += 1
            return
        self.yaw_rad, self.yaw_t_s = float(msg.yaw), now
        self._remember_pose(now)
        self._note_boot_ms(int(msg.time_boot_ms))

    def _remember_pose(self, now: float) -> None:
        pose, _ = self.pose(now)
        if pose is not None:
            if self._poses and self._poses[-1][0] > now:
                self._poses.clear()     # a clock that stepped back: what came before cannot be placed
            elif self._poses and self._poses[-1][0] == now:
                self._poses.pop()       # the same instant (position and attitude together): the newer
            self._poses.append((now, pose))

    def _note_boot_ms(self, t_ms: int) -> None:
        # an autopilot reboot starts its clock again: follow it down, not only up
        self.latest_boot_ms = t_ms if t_ms < self.latest_boot_ms - 10_000 else max(self.latest_boot_ms, t_ms)

    def _on_ekf(self, msg: MAVMessage, now: float) -> None:
        self.ekf_flags = int(msg.flags)

    def _on_estimator(self, msg: MAVMessage, now: float) -> None:
        self.estimator_flags = int(msg.flags)

    def _on_sys_status(self, msg: MAVMessage, now: float) -> None:
        self.sensors_health = int(msg.onboard_control_sensors_health)

    def _on_param(self, msg: MAVMessage, now: float) -> None:
        name = str(msg.param_id).rstrip("\x00")
        future = self._params.get(name)
        if future is not None and not future.done():
            future.set_result((float(msg.param_value), int(msg.param_type)))

    def _on_origin(self, msg: MAVMessage, now: float) -> None:
        if (where := _latlon(msg)) is None:
            self.dropped["gps_global_origin: out of range"] += 1
            return
        self.origin = where

    def _on_home(self, msg: MAVMessage, now: float) -> None:
        if (where := _latlon(msg)) is None:
            self.dropped["home_position: out of range"] += 1
            return
        self.home = where

    def _on_ack(self, msg: MAVMessage, now: float) -> None:
        if getattr(msg, "target_system", 0) not in (0, self.codec.system_id) or \
                getattr(msg, "target_component", 0) not in (0, self.component_id):
            return  # the answer to somebody else's command (a ground station on the same bus)
        future = self._acks.get(int(msg.command))
        if future is not None and not future.done() and msg.result != M.MAV_RESULT_IN_PROGRESS:
            future.set_result(int(msg.result))

    def _on_statustext(self, msg: MAVMessage, now: float) -> None:
        if self.on_statustext is not None:  # printable only: no terminal codes or fake log lines
            text = "".join(c if c.isprintable() else "?" for c in str(msg.text))
            self.on_statustext(int(msg.severity), text)

    def _on_mission(self, msg: MAVMessage, now: float) -> None:
        if self._mission.full():
            self.dropped["mission: nobody asked"] += 1  # only a download reads these
            return
        self._mission.put_nowait(msg)

    # --- state ----------------------------------------------------------------------------------

    @property
    def status(self) -> VehicleStatus:
        return VehicleStatus(self.mode, self.armed, self.system_status, self.ekf_flags, self.estimator_flags,
                             self.sensors_health)

    @property
    def ready(self) -> bool:
        """The autopilot's estimator has an absolute position (``Autopilot.ready``)."""
        return self.autopilot is not None and self.autopilot.ready(self.status)

    def pose(self, now: float) -> tuple[Pose2D | None, float]:
        """The latest pose and its age (the older of position and attitude)."""
        if self._local is None or self.yaw_rad is None:
            return None, math.inf
        pose = pose_from_local_position_ned(self._local, self.yaw_rad)
        return pose, now - min(self._local_t_s, self.yaw_t_s)

    def pose_near(self, t_s: float) -> Pose2D | None:
        """The remembered pose whose arrival is nearest ``t_s`` (the last POSE_HISTORY updates,
        a few seconds at the usual stream rates); None before the first or when ``t_s`` lies
        more than POSE_NEAR_S outside what is remembered."""
        if not self._poses:
            return None
        times = [t for t, _ in self._poses]
        i = bisect.bisect_left(times, t_s)
        best = min((j for j in (i - 1, i) if 0 <= j < len(times)), key=lambda j: abs(times[j] - t_s))
        return self._poses[best][1] if abs(times[best] - t_s) <= POSE_NEAR_S else None

    @property
    def pose_t_s(self) -> float:
        """Arrival time of the latest LOCAL_POSITION_NED (-inf before the first)."""
        return self._local_t_s

    def ground_speed_mps(self) -> float | None:
        """Horizontal speed from the latest LOCAL_POSITION_NED (None before the first)."""
        if self._local is None:
            return None
        return math.hypot(float(self._local.vx), float(self._local.vy))

    def range_snapshot(self, now: float) -> RangeSnapshot | None:
        snap = self.ranges.snapshot(now)
        for note in self.ranges.take_notes():
            log.warning("%s", note)
        return snap

    def link_age_s(self, now: float) -> float:
        return now - self.last_heard_t_s

    # --- commands -------------------------------------------------------------------------------

    async def wait_autopilot(self, timeout_s: float) -> tuple[int, int]:
        try:
            await asyncio.wait_for(self._found.wait(), self.clock.wall(timeout_s))
        except TimeoutError:
            raise LinkError(f"no autopilot HEARTBEAT on {self.transport.name} within {timeout_s:g} s") from None
        assert self.target is not None
        return self.target

    async def command(self, command: int, *params: float, timeout_s: float = 1.0, attempts: int = 5) -> int:
        """COMMAND_LONG with retries (confirmation counts up); returns the MAV_RESULT. Five
        tries: on a link losing 20 % each way one try fails 36 % of the time, five 0.6 %."""
        if self.target is None:
            raise LinkError("no autopilot yet")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for confirmation in range(attempts):
            future: asyncio.Future[int] = asyncio.get_running_loop().create_future()
            self._acks[command] = future
            self.send(M.MAVLink_command_long_message(self.target[0], self.target[1], command, confirmation, *p))
            try:
                return await asyncio.wait_for(future, self.clock.reply_timeout(timeout_s))
            except TimeoutError:
                continue
            finally:
                self._acks.pop(command, None)
        raise LinkError(f"no COMMAND_ACK for command {command} after {attempts} tries")

    async def command_ok(self, command: int, *params: float, text: str = "") -> None:
        result = await self.command(command, *params)
        if result != M.MAV_RESULT_ACCEPTED:
            raise CommandRejectedError(command, result, text or RESULT_NAMES.get(result, str(result)))

    async def request_streams(self, rates_hz: dict[int, float]) -> bool:
        """SET_MESSAGE_INTERVAL per message; REQUEST_DATA_STREAM groups if any is refused."""
        ok = True
        for msg_id, hz in rates_hz.items():
            try:
                result = await self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
            except LinkError:
                result = -1
            ok = ok and result == M.MAV_RESULT_ACCEPTED
        if not ok and self.target is not None and self.autopilot is not None and self.autopilot.stream_fallback:
            fastest = int(max(rates_hz.values()))
            for stream in (M.MAV_DATA_STREAM_POSITION, M.MAV_DATA_STREAM_EXTRA1, M.MAV_DATA_STREAM_EXTRA3,
                           M.MAV_DATA_STREAM_EXTENDED_STATUS):
                self.send(M.MAVLink_request_data_stream_message(self.target[0], self.target[1], stream, fastest, 1))
        return ok

    async def fresh_heartbeat(self, timeout_s: float = 1.5) -> bool:
        """Wait for the next autopilot HEARTBEAT (so mode and armed are current)."""
        self.heartbeat_seen.clear()
        try:
            await asyncio.wait_for(self.heartbeat_seen.wait(), self.clock.reply_timeout(timeout_s))
        except TimeoutError:
            return False
        return True

    async def request_message(self, msg_id: int) -> None:
        with contextlib.suppress(LinkError):
            await self.command(M.MAV_CMD_REQUEST_MESSAGE, msg_id)

    async def set_mode(self, mode: int) -> None:
        if self.autopilot is None:
            raise LinkError("no autopilot yet")
        await self.command_ok(M.MAV_CMD_DO_SET_MODE, *self.autopilot.mode_request(mode).params(),
                              text=f"mode {self.autopilot.mode_name(mode)} refused")

    async def read_param(self, name: str, timeout_s: float = 1.0, attempts: int = 3) -> float:
        """A parameter's value (PARAM_REQUEST_READ by name), decoded as the autopilot encodes it."""
        if self.target is None or self.autopilot is None:
            raise LinkError("no autopilot yet")
        for _ in range(attempts):
            future: asyncio.Future[tuple[float, int]] = asyncio.get_running_loop().create_future()
            self._params[name] = future
            self.send(M.MAVLink_param_request_read_message(self.target[0], self.target[1], name.encode(), -1))
            try:
                value, kind = await asyncio.wait_for(future, self.clock.reply_timeout(timeout_s))
                return self.autopilot.decode_param(value, kind)
            except TimeoutError:
                continue
            finally:
                self._params.pop(name, None)
        raise LinkError(f"no PARAM_VALUE for {name} after {attempts} tries")

    async def arm(self) -> None:
        await self.command_ok(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, text="arming refused")

    def send_setpoint(self, command: VelocityCommand) -> None:
        if self.target is None or self.autopilot is None:
            return
        t_ms = int(self.clock.now() * 1000) & 0xFFFFFFFF
        self.send(self.autopilot.setpoint(command, t_ms, self.target[0], self.target[1]))

    def say(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        """A STATUSTEXT for the ground station (Mission Planner / QGC show it)."""
        self.send(M.MAVLink_statustext_message(severity, text.encode("utf-8", "replace")[:50]))

    async def download_mission(self, timeout_s: float = 2.0) -> list[Waypoint]:
        """The vehicle's mission; NAV_WAYPOINT items after home (seq 0) in global frames."""
        if self.target is None:
            raise LinkError("no autopilot yet")
        while not self._mission.empty():
            self._mission.get_nowait()
        sys_id, comp = self.target
        count = await self._mission_reply(lambda: self.send(M.MAVLink_mission_request_list_message(sys_id, comp, 0)),
                                          "MISSION_COUNT", None, timeout_s)
        points: list[Waypoint] = []
        for seq in range(int(count.count)):
            item = await self._mission_reply(
                lambda seq=seq: self.send(M.MAVLink_mission_request_int_message(sys_id, comp, seq, 0)),  # type: ignore[misc]
                "MISSION_ITEM_INT", seq, timeout_s)
            if (seq > 0 and item.command == M.MAV_CMD_NAV_WAYPOINT and item.frame in (0, 3, 5, 6, 10, 11)
                    and abs(item.x) <= 900_000_000 and abs(item.y) <= 1_800_000_000
                    and (item.x, item.y) != (0, 0)):  # 0,0 means "here" to ArduPilot, not a goal
                points.append(Waypoint(seq, item.x * 1e-7, item.y * 1e-7))
        self.send(M.MAVLink_mission_ack_message(sys_id, comp, M.MAV_MISSION_ACCEPTED, 0))
        return points

    async def _mission_reply(self, ask: Callable[[], None], kind: str, seq: int | None,
                             timeout_s: float) -> MAVMessage:
        for _ in range(3):
            ask()
            deadline = self.clock.now() + timeout_s
            while (left := deadline - self.clock.now()) > 0:
                try:
                    msg = await asyncio.wait_for(self._mission.get(), self.clock.reply_timeout(left))
                except TimeoutError:
                    break
                if msg.get_type() == kind and (seq is None or msg.seq == seq):
                    return msg
        raise LinkError(f"mission download: no {kind} from the vehicle")


def _latlon(msg: MAVMessage) -> tuple[float, float] | None:
    lat, lon = msg.latitude * 1e-7, msg.longitude * 1e-7
    return (lat, lon) if -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 else None


_HANDLERS: dict[str, Callable[[Vehicle, MAVMessage, float], None]] = {
    "HEARTBEAT": Vehicle._on_heartbeat,
    "LOCAL_POSITION_NED": Vehicle._on_local,
    "ATTITUDE": Vehicle._on_attitude,
    "EKF_STATUS_REPORT": Vehicle._on_ekf,
    "ESTIMATOR_STATUS": Vehicle._on_estimator,
    "SYS_STATUS": Vehicle._on_sys_status,
    "PARAM_VALUE": Vehicle._on_param,
    "GPS_GLOBAL_ORIGIN": Vehicle._on_origin,
    "HOME_POSITION": Vehicle._on_home,
    "COMMAND_ACK": Vehicle._on_ack,
    "STATUSTEXT": Vehicle._on_statustext,
    "MISSION_COUNT": Vehicle._on_mission,
    "MISSION_ITEM_INT": Vehicle._on_mission,
    "MISSION_ACK": Vehicle._on_mission,
}
