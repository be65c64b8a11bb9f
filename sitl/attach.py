"""``rover-iba-sitl --attach``: the world's obstacles for a MAVLink SITL that is not ours.

ArduPilot's own SITL simulates the vehicle but knows nothing of a world file, and its simulated
proximity sensor does not see fence polygons in general (shared/ardupilot/README.md). Attached,
the bundled simulator is not the autopilot but the range sensors of one: it reads the true pose
the SITL publishes, ray-casts the world with the same sensor model as the bundled SITL
(:mod:`rover_iba.sensing`, faults from :mod:`sitl.sensor_faults`) and sends what real sensors
send, from component 158 (MAV_COMP_ID_PERIPHERAL), as a lidar bridge or a proximity sensor would:

* lidar layouts: OBSTACLE_DISTANCE (72 slots, MAV_FRAME_BODY_FRD);
* proximity and rangefinder layouts: one DISTANCE_SENSOR per beam (id = beam index,
  orientation = its 45-degree sector), which ArduPilot takes with ``PRX1_TYPE 2`` and re-streams
  as its own 8 sectors (DISTANCE_SENSOR ids 10-17), the picture the service reads.

Pose: SIMSTATE (ArduPilot's true simulated attitude and position, ``ardupilotmega`` message 164)
or, from a PX4 SITL (HEARTBEAT autopilot 12), HIL_STATE_QUATERNION (115), which PX4 fills from
its simulator's ground truth (``vehicle_attitude_groundtruth``, ``vehicle_global_position_
groundtruth``: SIH publishes them) and stamps with time_usec 0, so its time is the newest
time_boot_ms of the same link; both asked for with SET_MESSAGE_INTERVAL. A SITL that sends
neither is followed by its estimate (GLOBAL_POSITION_INT and ATTITUDE) instead, and the run says
so: ground truth is then only as true as the EKF. The estimate is kept beside the truth either
way, and how far it strays from it is in the stats (``estimate_error_*``).

Where the ranges go: to the attached SITL (ArduPilot takes them as its proximity sensor and
forwards or re-streams them to the companion), or, with ``ranges_to``, straight to the
companion's own UDP port, as a lidar bridge behind mavlink-router reaches it on a PX4 rover
(PX4 neither forwards nor re-streams them).

The world's start is put where the SITL's vehicle is first seen, so start the SITL at the place
and heading ``--print-home`` gives (its ``--home``), before the rover moves.

Time is the SITL's: every rate and every trajectory stamp follows the autopilot's time_boot_ms,
so the attachment keeps pace with a SITL at any ``--speedup`` and with one that falls behind.
The ground-truth trajectory flags every sample where the body overlaps an obstacle: the SITL's
vehicle drives through walls it cannot see, so a collision here is the service's fault.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import enum
import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from rover_iba.config import RoverConfig
from rover_iba.errors import LinkError
from rover_iba.kinematics import body_gap
from rover_iba.link.endpoint import parse_endpoint
from rover_iba.link.transport import Transport, make_transport
from rover_iba.mavlink.codec import bearing_orientation, distance_sensor_message, obstacle_distance_message
from rover_iba.mavlink.dialect import MAVMessage, mavlink
from rover_iba.mavlink.framing import FrameCodec
from rover_iba.mavlink.geodesy import latlon_from_ned, ned_from_latlon
from rover_iba.mavlink.signing import Signing
from rover_iba.sensing import RangeSimulator
from rover_iba.types import Pose2D, RangeScan, wrap_angle
from rover_iba.world import World
from sitl.sensor_faults import SensorFaults

log = logging.getLogger("sitl.attach")
M = mavlink
COMPONENT = M.MAV_COMP_ID_PERIPHERAL   # 158: a lidar bridge's usual id
POSE_RATE_HZ = 25.0                    # SIMSTATE and time; ArduPilot refuses faster than its 50 Hz loop allows
SIMSTATE_WAIT_S = 3.0                  # no SIMSTATE by then (SITL seconds): follow the estimate
REQUEST_RETRY_S = 1.0
ANCHOR_WARN_M = 5.0
ANCHOR_WARN_RAD = math.radians(5.0)


class PoseSource(enum.Enum):
    SIMSTATE = "simstate"   # the simulator's truth (ArduPilot)
    HIL_STATE = "hil_state_quaternion"   # the simulator's truth (PX4)
    ESTIMATE = "estimate"   # GLOBAL_POSITION_INT + ATTITUDE: the autopilot's EKF


@dataclass
class AttachStats:
    pose_source: str = ""
    autopilot: str = ""
    sim_s: float = 0.0
    wall_s: float = 0.0
    speedup_achieved: float = 0.0
    poses: int = 0
    range_messages: int = 0
    collisions: int = 0
    min_clearance_m: float = math.inf   # body to nearest obstacle over the run
    anchor_lat_deg: float = 0.0
    anchor_lon_deg: float = 0.0
    anchor_offset_m: float = 0.0        # first pose seen vs. the place --print-home gives
    anchor_yaw_error_deg: float = 0.0
    bad_frames: int = 0
    estimate_error_max_m: float = 0.0   # the autopilot's estimate (GLOBAL_POSITION_INT) from the truth
    estimate_error_p95_m: float = 0.0
    estimate_yaw_error_max_deg: float = 0.0


def sitl_home(world: World) -> tuple[float, float, float, float]:
    """(lat, lon, alt, heading deg) to start a SITL at the world's start (``--home`` / ``-l``)."""
    lat, lon = latlon_from_ned(world.home.lat_deg, world.home.lon_deg, world.start.x_m, world.start.y_m)
    return lat, lon, world.home.alt_m, math.degrees(world.start.yaw_rad) % 360.0


def range_messages(config: RoverConfig, kind: str, scan: RangeScan, t_ms: int) -> list[MAVMessage]:
    """What the sensors send for one scan: OBSTACLE_DISTANCE for a lidar, else a DISTANCE_SENSOR
    per beam (a missing reading is not sent, as a sensor with no valid return sends nothing)."""
    if kind == "lidar":
        msg = obstacle_distance_message(t_ms * 1000, scan)
        return [] if msg is None else [msg]
    out = []
    for i, beam in enumerate(config.sensors.beams):
        r = float(scan.range_m[i])
        orientation = bearing_orientation(beam.bearing_rad)
        if math.isnan(r) or orientation is None:
            continue
        out.append(distance_sensor_message(t_ms, i, orientation, r, beam.min_range_m, beam.max_range_m,
                                           beam.fov_rad))
    return out


class Attachment:
    """Sans-IO: feed it every message from the SITL (:meth:`handle`); it says what to send."""

    def __init__(self, world: World, config: RoverConfig, kind: str, faults: SensorFaults | None = None,
                 seed: int = 1, range_rate_hz: float = 10.0) -> None:
        self.world, self.config, self.kind = world, config, kind
        self.solids = world.solids
        self.sensors = RangeSimulator(config.sensors)
        self.faults = faults or SensorFaults()
        self.rng = np.random.default_rng(seed)
        self.period_ms = max(1, round(1000.0 / range_rate_hz))
        self.system_id: int | None = None
        self.autopilot_component = 1
        self.px4 = False                      # a PX4 SITL: its truth is HIL_STATE_QUATERNION
        self.t_ms: int | None = None          # the SITL's time_boot_ms, newest seen
        self._t0_ms: int | None = None        # its value at the first pose (t = 0 of the run)
        self.source: PoseSource | None = None
        self.pose: Pose2D | None = None
        self.anchor: tuple[float, float] | None = None
        self._yaw_est: float | None = None
        self._next_range_ms: int | None = None
        self._asked: dict[int, float] = {}    # message id -> SITL seconds it was last asked for
        self._acked: set[int] = set()
        self._outstanding: list[int] = []      # ids asked for, in order, not yet answered
        self._first_ask_ms: int | None = None  # SITL time of the first request: SIMSTATE's wait starts there
        self.in_contact = False
        self.stats = AttachStats()
        self.rows: list[tuple[float, float, float, float, float, int, float]] = []  # since last drain
        self._last_row: tuple[float, float, float] | None = None
        self.events: list[str] = []
        self._truth_latlon: tuple[float, float, float] | None = None   # (lat, lon, yaw) of the latest truth
        self._estimate_errors: list[float] = []

    # --- incoming -------------------------------------------------------------------------------

    def handle(self, msg: MAVMessage) -> None:
        kind = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if self.system_id is None:
            if kind == "HEARTBEAT" and msg.autopilot != M.MAV_AUTOPILOT_INVALID:
                self.system_id, self.autopilot_component = src_sys, src_comp
                self.px4 = msg.autopilot == M.MAV_AUTOPILOT_PX4
                self.stats.autopilot = f"{src_sys}/{src_comp} autopilot {msg.autopilot} type {msg.type}"
                self.events.append(f"autopilot {self.stats.autopilot}")
            return
        if (src_sys, src_comp) != (self.system_id, self.autopilot_component):
            return
        t_ms = getattr(msg, "time_boot_ms", None)
        if isinstance(t_ms, int) and kind in ("SYSTEM_TIME", "ATTITUDE", "GLOBAL_POSITION_INT"):
            self.t_ms = t_ms if self.t_ms is None else max(self.t_ms, t_ms)
            if self._asked and self._first_ask_ms is None:
                self._first_ask_ms = self.t_ms
        if kind == "HEARTBEAT" and msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and self._t0_ms is not None:
            self.faults.armed(self.sim_s())    # faults given ``since=arm`` count from here (the sensors' clock)
        if kind == "COMMAND_ACK" and msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            # an ACK does not say which message id it answers: ArduPilot answers commands in the
            # order they came, so it answers the oldest request still outstanding
            answered = self._outstanding.pop(0) if self._outstanding else None
            if msg.result == M.MAV_RESULT_ACCEPTED:
                if answered is not None:
                    self._acked.add(answered)
            else:
                self.events.append(f"SET_MESSAGE_INTERVAL refused (MAV_RESULT {msg.result}); asking again")
        elif kind == "SIMSTATE":
            if self.source is not PoseSource.SIMSTATE:
                if self.source is PoseSource.ESTIMATE:
                    self.events.append("SIMSTATE arrived late: ground truth from now on")
                self.source = PoseSource.SIMSTATE
            self._pose_at(msg.lat * 1e-7, msg.lng * 1e-7, float(msg.yaw))
        elif kind == "HIL_STATE_QUATERNION" and self.px4:
            if self.source is not PoseSource.HIL_STATE:
                if self.source is PoseSource.ESTIMATE:
                    self.events.append("HIL_STATE_QUATERNION arrived late: ground truth from now on")
                self.source = PoseSource.HIL_STATE
            self._pose_at(msg.lat * 1e-7, msg.lon * 1e-7, yaw_from_quaternion(msg.attitude_quaternion))
        elif kind == "ATTITUDE":
            self._yaw_est = float(msg.yaw)
        elif kind == "GLOBAL_POSITION_INT" and self.source in TRUTH:
            self._compare_estimate(msg.lat * 1e-7, msg.lon * 1e-7)
        elif kind == "GLOBAL_POSITION_INT" and self.source not in TRUTH:
            if self.source is None and not self._simstate_overdue():
                return
            if self.source is None:
                self.source = PoseSource.ESTIMATE
                self.events.append("no SIMSTATE from this SITL: following its estimate "
                                   "(GLOBAL_POSITION_INT + ATTITUDE); ground truth is the EKF's")
            if self._yaw_est is not None:
                self._pose_at(msg.lat * 1e-7, msg.lon * 1e-7, self._yaw_est)

    def _compare_estimate(self, lat: float, lon: float) -> None:
        """How far the autopilot's estimate is from the truth (both at the latest time seen)."""
        if self._truth_latlon is None or (lat, lon) == (0.0, 0.0) or not (math.isfinite(lat) and math.isfinite(lon)):
            return
        t_lat, t_lon, t_yaw = self._truth_latlon
        north, east = ned_from_latlon(t_lat, t_lon, lat, lon)
        self._estimate_errors.append(math.hypot(north, east))
        s = self.stats
        s.estimate_error_max_m = max(s.estimate_error_max_m, self._estimate_errors[-1])
        if self._yaw_est is not None:
            s.estimate_yaw_error_max_deg = max(s.estimate_yaw_error_max_deg,
                                               math.degrees(abs(wrap_angle(self._yaw_est - t_yaw))))
        if len(self._estimate_errors) % 25 == 0:
            s.estimate_error_p95_m = float(np.percentile(self._estimate_errors, 95))

    def _simstate_overdue(self) -> bool:
        """SIMSTATE_WAIT_S of SITL time since it was first asked for (a SITL that booted long ago
        still gets its chance to answer)."""
        if self.t_ms is None or self._first_ask_ms is None:
            return False
        return self.t_ms - self._first_ask_ms >= SIMSTATE_WAIT_S * 1000.0

    def sim_s(self) -> float:
        if self.t_ms is None or self._t0_ms is None:
            return 0.0 if self.t_ms is None else self.t_ms / 1000.0
        return (self.t_ms - self._t0_ms) / 1000.0

    def _pose_at(self, lat: float, lon: float, yaw: float) -> None:
        if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(yaw)) or (lat, lon) == (0.0, 0.0):
            return
        if self.source in TRUTH:
            self._truth_latlon = (lat, lon, yaw)
        start = self.world.start
        if self.anchor is None:
            self.anchor = (lat, lon)
            self._t0_ms = self.t_ms
            want = sitl_home(self.world)
            north, east = ned_from_latlon(want[0], want[1], lat, lon)
            s = self.stats
            s.anchor_lat_deg, s.anchor_lon_deg = lat, lon
            s.anchor_offset_m = math.hypot(north, east)
            s.anchor_yaw_error_deg = math.degrees(abs(wrap_angle(yaw - start.yaw_rad)))
            s.pose_source = self.source.value if self.source else ""
            if s.anchor_offset_m > ANCHOR_WARN_M or math.radians(s.anchor_yaw_error_deg) > ANCHOR_WARN_RAD:
                self.events.append(f"the SITL's vehicle is {s.anchor_offset_m:.1f} m and {s.anchor_yaw_error_deg:.0f} "
                                   "deg from where --print-home puts the world's start: the world starts "
                                   "where the vehicle is, but its heading is the SITL's")
        north, east = ned_from_latlon(self.anchor[0], self.anchor[1], lat, lon)
        self.pose = Pose2D(start.x_m + north, start.y_m + east, wrap_angle(yaw))
        self.stats.poses += 1
        self._ground_truth(self.pose)

    def _ground_truth(self, pose: Pose2D) -> None:
        t = self.sim_s()
        clearance = body_gap(self.config.vehicle, self.solids, pose.x_m, pose.y_m, pose.yaw_rad)  # a car: its rectangle
        self.stats.min_clearance_m = min(self.stats.min_clearance_m, clearance)
        collided = clearance < 0.0
        if collided and not self.in_contact:
            self.stats.collisions += 1
            self.events.append(f"SIM: collision at N{pose.x_m:.1f} E{pose.y_m:.1f} (t {t:.1f} s)")
        self.in_contact = collided
        speed = 0.0
        if self._last_row is not None and t > self._last_row[0]:
            speed = math.hypot(pose.x_m - self._last_row[1], pose.y_m - self._last_row[2]) / (t - self._last_row[0])
        self._last_row = (t, pose.x_m, pose.y_m)
        self.rows.append((t, pose.x_m, pose.y_m, pose.yaw_rad, speed, int(collided), clearance))

    # --- outgoing -------------------------------------------------------------------------------

    def requests(self) -> list[MAVMessage]:
        """SET_MESSAGE_INTERVAL for the pose and time streams, repeated until accepted."""
        if self.system_id is None:
            return []
        now = (self.t_ms or 0) / 1000.0
        out = []
        truth = M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION if self.px4 else M.MAVLINK_MSG_ID_SIMSTATE
        for msg_id in (truth, M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_ATTITUDE,
                       M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            if msg_id in self._acked:
                continue
            last = self._asked.get(msg_id)
            if last is not None and abs(now - last) < REQUEST_RETRY_S:
                continue
            self._asked[msg_id] = now
            if msg_id in self._outstanding:
                self._outstanding.remove(msg_id)
            self._outstanding.append(msg_id)
            if self._first_ask_ms is None:
                self._first_ask_ms = self.t_ms   # None before any time: the first one heard
            out.append(M.MAVLink_command_long_message(self.system_id, self.autopilot_component,
                                                      M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                                      1e6 / POSE_RATE_HZ, 0, 0, 0, 0, 0))
        return out

    def due(self) -> list[MAVMessage]:
        """Range messages once per period of SITL time, from the latest pose."""
        if self.pose is None or self.t_ms is None:
            return []
        if self._next_range_ms is not None and self.t_ms < self._next_range_ms:
            return []
        if self._next_range_ms is None or self.t_ms - self._next_range_ms > self.period_ms:
            self._next_range_ms = self.t_ms    # first, or far behind: no burst to catch up
        self._next_range_ms += self.period_ms  # on the period's grid, not drifting by each late call
        t = self.sim_s()
        if self.faults.ranges_stopped(t):
            return []
        scan = self.faults.scan(self.sensors.scan(self.solids, self.pose, self.rng), t, self.rng)
        out = range_messages(self.config, self.kind, scan, self.t_ms)
        self.stats.range_messages += len(out)
        return out

    def finish(self) -> AttachStats:
        """The stats with the estimate's error over the whole run."""
        if self._estimate_errors:
            self.stats.estimate_error_p95_m = float(np.percentile(self._estimate_errors, 95))
        return self.stats

    def drain_rows(self) -> list[tuple[float, float, float, float, float, int, float]]:
        rows, self.rows = self.rows, []
        return rows

    def drain_events(self) -> list[str]:
        events, self.events = self.events, []
        return events


TRUTH = (PoseSource.SIMSTATE, PoseSource.HIL_STATE)


def yaw_from_quaternion(q: tuple[float, float, float, float] | list[float]) -> float:
    """Yaw (rad, clockwise from north) of a (w, x, y, z) NED attitude quaternion."""
    w, x, y, z = (float(c) for c in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


TRAJECTORY_COLUMNS = ["t_s", "x_m", "y_m", "yaw_rad", "speed_mps", "collided", "clearance_m"]


async def run_attached(att: Attachment, connect: str, trajectory: Path | None, stop: asyncio.Event,
                       duration_s: float | None = None, signing: Signing | None = None,
                       ranges_to: str | None = None) -> AttachStats:
    """Connect (tcp:HOST:PORT to a SITL's serial port, or udp:PORT for its ``udpclient``), feed
    the SITL ranges until ``stop`` or ``duration_s`` SITL seconds, write the ground truth.
    ``ranges_to`` (udpout:HOST:PORT): send the ranges there instead, to the companion itself."""
    transport: Transport = make_transport(parse_endpoint(connect, "--attach"))
    codec = FrameCodec(1, COMPONENT, signing)   # a signed link: ArduPilot drops unsigned frames but on channel 0
    await transport.open()
    out: Transport = transport
    if ranges_to is not None:
        out = make_transport(parse_endpoint(ranges_to, "--ranges-to"))
        await out.open()
    out_file: TextIO | None = None
    writer = None
    if trajectory is not None:
        out_file = open(trajectory, "w", newline="", encoding="utf-8")  # noqa: SIM115
        writer = csv.writer(out_file)
        writer.writerow(TRAJECTORY_COLUMNS)
    wall0 = time.monotonic()

    def send(msg: MAVMessage) -> None:
        transport.send(codec.encode(msg))

    async def beat() -> None:
        # a HEARTBEAT each wall second: on UDP the SITL learns where to send only from us
        while True:
            send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                             M.MAV_STATE_ACTIVE, 3))
            await asyncio.sleep(0.2 if att.system_id is None else 1.0)

    def take(data: bytes) -> None:
        from_autopilot = False
        for msg in codec.feed(data, datagram=transport.datagram):
            att.handle(msg)
            from_autopilot |= (msg.get_srcSystem(), msg.get_srcComponent()) == (
                att.system_id, att.autopilot_component)
        if from_autopilot:
            transport.confirm_source()   # a listening UDP link replies to the SITL from now on
        if att.system_id is not None:
            codec.system_id = att.system_id   # a sensor of the vehicle shares its system id

    beater = asyncio.create_task(beat(), name="attach-heartbeat")
    reader = asyncio.ensure_future(transport.recv())
    stopper = asyncio.ensure_future(stop.wait())
    try:
        while not stop.is_set():
            done, _ = await asyncio.wait({reader, stopper}, return_when=asyncio.FIRST_COMPLETED)
            if reader not in done:
                break
            try:
                data = reader.result()
            except LinkError as exc:
                log.warning("attach: link closed: %s", exc)
                break
            take(data)
            closed = False
            while transport.pending() and not closed:   # all that is queued, to its newest pose, before a scan
                try:
                    take(await transport.recv())   # already queued: returns at once
                except LinkError as exc:
                    log.warning("attach: link closed: %s", exc)
                    closed = True
            if not closed:
                reader = asyncio.ensure_future(transport.recv())
                for msg in att.requests():
                    send(msg)
                for msg in att.due():
                    out.send(codec.encode(msg))
            for text in att.drain_events():   # what the last batch saw is written, closed or not
                log.warning("attach: %s", text)
            rows = att.drain_rows()
            if writer is not None:
                for r in rows:
                    writer.writerow([f"{r[0]:.3f}", f"{r[1]:.4f}", f"{r[2]:.4f}", f"{r[3]:.5f}", f"{r[4]:.4f}",
                                     r[5], f"{r[6]:.4f}"])
            if closed or (duration_s is not None and att.sim_s() >= duration_s):
                break
    finally:
        for task in (beater, reader, stopper):
            task.cancel()
        for task in (beater, reader, stopper):
            with contextlib.suppress(asyncio.CancelledError, LinkError):
                await task
        transport.close()
        if out is not transport:
            out.close()
        if out_file is not None:
            out_file.close()
    s = att.finish()
    s.wall_s = time.monotonic() - wall0
    s.sim_s = att.sim_s()
    s.speedup_achieved = s.sim_s / s.wall_s if s.wall_s > 0 else 0.0
    s.bad_frames = codec.counters.bad_frames
    s.pose_source = att.source.value if att.source else ""
    return s


def stats_json(stats: AttachStats) -> str:
    doc = asdict(stats)
    if not math.isfinite(doc["min_clearance_m"]):
        doc["min_clearance_m"] = None
    return json.dumps(doc, sort_keys=True)
