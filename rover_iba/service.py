"""The companion service: one fixed-rate control loop from MAVLink state to setpoints.

Start-up (each step bounded and announced): find the autopilot and learn which it is
(``rover_iba.autopilot``: ArduPilot Rover or PX4), ask for pose, attitude and ranges at
``stream_rate_hz``, read what the setpoint rule needs from its parameters (PX4), wait for an
absolute position, resolve the goal (local NED, lat/lon through the EKF origin, or the vehicle's
mission), switch to the autopilot's drive mode (GUIDED; OFFBOARD after a second of setpoints)
and, only when asked (``--arm``), arm.

The loop runs at the planner's control rate. Each tick is released by the first range message
after three quarters of the period (or at one and a quarter periods if none comes), so the
setpoint follows the data that causes it within a few milliseconds, and it first applies every
frame the link holds (``Vehicle.drain``, which reads the socket or port there and then): a tick
released late would otherwise run ahead of the event loop's reader and judge frames two turns
old. Safety lives here, not in the planners: stale pose or ranges give zero-velocity
setpoints; a silent autopilot is a lost link (nothing but stops is sent, and only fresh data
resumes); a mode other than the drive mode means the pilot has taken over and the service
stops commanding at once and never switches back; a signal sends zero velocity and HOLD (PX4:
AUTO.LOITER). Nothing in the loop depends on the autopilot but through its
:class:`~rover_iba.autopilot.Autopilot`. Events go to the log and,
as STATUSTEXT, to the ground station.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import enum
import json
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from rover_iba.autopilot import Autopilot
from rover_iba.clock import Clock
from rover_iba.config import RoverConfig, VehicleLimits
from rover_iba.errors import CommandRejectedError, ConfigError, LinkError
from rover_iba.gates import (
    End,
    Gate,
    LifetimeGate,
    LinkGate,
    OrdersGate,
    PauseGate,
    PilotGate,
    Pipeline,
    PoseGate,
    RangeGate,
    StaleGate,
    StallGate,
    Stop,
    Tick,
)
from rover_iba.kinematics import car_body
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink.dialect import mavlink
from rover_iba.mavlink.geodesy import ned_from_latlon
from rover_iba.orders import Orders
from rover_iba.planners import make_planner
from rover_iba.samples import SampleRing
from rover_iba.sanity import PoseCheck, RangeGuard
from rover_iba.squeeze_log import SqueezeLog
from rover_iba.types import Observation, PlanStatus, Point2D, RangeScan, VelocityCommand
from rover_iba.vanish import VanishGuard

log = logging.getLogger("rover_iba.service")
M = mavlink
STOP = VelocityCommand(0.0, 0.0)
STREAM_CHECK_S = 2.0
SECTORS_UNUSED_HZ = 1.0   # DISTANCE_SENSOR when only the proximity sectors, unused beside a lidar, would come
DISCOVERY_S = 3.0   # with autopilot_system auto: how long to listen for other autopilots
MODE_ATTEMPTS = 3   # drive-mode requests, for an autopilot that wants setpoints streaming first
LATENCY_SAMPLES = 72_000  # the last hour at 20 Hz: bounded memory for long runs
T = TypeVar("T")
Listener = Callable[[str, dict[str, Any]], None]


class Outcome(enum.IntEnum):
    """The process exit code of each way a run can end."""

    REACHED = 0
    NOT_READY = 1        # the vehicle never became ready, or refused the drive mode / arming
    USAGE = 2            # bad command line or configuration
    UNREACHABLE = 3
    LINK_LOST = 4
    PILOT_OVERRIDE = 5   # the mode left the drive mode (or the rover was disarmed) under us
    INTERRUPTED = 130    # SIGINT / SIGTERM


@dataclass(frozen=True)
class GoalSpec:
    """A goal as the user gave it: local NED metres, or lat/lon, or 'the vehicle's mission'."""

    north_m: float | None = None
    east_m: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    mission: bool = False


@dataclass
class RunStats:
    outcome: str = ""
    message: str = ""
    time_s: float = 0.0
    path_length_m: float = 0.0
    goals_reached: int = 0
    drive_s: float = 0.0   # time spent in the control loop (the rest is start-up and shutdown)
    ticks: int = 0
    stale_ticks: int = 0
    stalls: int = 0        # ticks that came more than link_timeout_s late (process stopped or starved)
    pose_jumps: int = 0
    frozen_ticks: int = 0
    guarded_beams: int = 0  # beam readings the range guard made more cautious
    held_beams: int = 0     # readings that jumped to "nothing" and were held at the obstacle
    lifetime_limited: int = 0  # setpoints slowed so they are safe to run to the autopilot's timeout
    lifetime_pivoted: int = 0  # of those, turned into a turn on the spot
    unrunnable: int = 0        # commands the autopilot cannot run (PX4 rover: reverse, on the spot), sent as stops
    stops: dict[str, int] = field(default_factory=dict)   # ticks the gates stopped the rover, by reason
    latency_ms: SampleRing = field(default_factory=lambda: SampleRing(LATENCY_SAMPLES))
    range_drops: dict[str, int] = field(default_factory=dict)
    link_drops: dict[str, int] = field(default_factory=dict)
    frames: dict[str, int] = field(default_factory=dict)   # the codec's counters (received, bad, unsigned, ...)
    goals_accepted: int = 0
    goals_refused: int = 0
    mode_retries: int = 0    # drive-mode refusals asked again (PX4: OFFBOARD before it saw the stream)

    def absorb(self, pipeline: Pipeline, lifetime: LifetimeGate) -> None:
        """Fold one goal's gate counters into the run's."""
        for reason, n in pipeline.stops.items():
            self.stops[reason] = self.stops.get(reason, 0) + n
        self.stale_ticks += pipeline.stops["stale pose"] + pipeline.stops["stale ranges"]
        self.frozen_ticks += pipeline.stops["position frozen"]
        for gate in pipeline.gates:
            if isinstance(gate, StallGate):
                self.stalls += gate.stalls
            elif isinstance(gate, PoseGate):
                self.pose_jumps += gate.jumps
            elif isinstance(gate, RangeGate):
                self.guarded_beams += gate.guarded_beams
                self.held_beams += gate.held_beams
        self.lifetime_limited += lifetime.limited
        self.lifetime_pivoted += lifetime.pivoted

    def collect_drops(self, vehicle: Vehicle) -> None:
        self.range_drops = dict(vehicle.ranges.dropped)
        self.link_drops = dict(vehicle.dropped)
        self.frames = dataclasses.asdict(vehicle.codec.counters)

    def to_json(self) -> str:
        doc: dict[str, object] = {k: v for k, v in self.__dict__.items() if k != "latency_ms"}
        lat = self.latency_ms.values()
        doc["latency_ms_p50"] = float(np.percentile(lat, 50)) if len(lat) else None
        doc["latency_ms_p99"] = float(np.percentile(lat, 99)) if len(lat) else None
        doc["latency_samples"] = len(lat)
        return json.dumps(doc, sort_keys=True, default=str, allow_nan=False)


class RunEnded(Exception):
    def __init__(self, outcome: Outcome, message: str) -> None:
        super().__init__(message)
        self.outcome = outcome
        self.message = message


def nearest_m(scan: RangeScan) -> float | None:
    """The scan's nearest return, or None if it has none."""
    finite = scan.range_m[np.isfinite(scan.range_m)]
    return float(finite.min()) if finite.size else None


class Service:
    def __init__(self, config: RoverConfig, vehicle: Vehicle, clock: Clock, planner: str | None = None,
                 arm: bool = False, stop: asyncio.Event | None = None) -> None:
        self.config = config
        self.vehicle = vehicle
        self.clock = clock
        self.planner_name = planner or config.planner.name
        self.arm = arm
        self.stop = stop or asyncio.Event()
        self.stats = RunStats()
        self._announced: set[str] = set()
        vehicle.on_statustext = self._autopilot_text
        self.orders = Orders()           # goals and commands from outside (--serve)
        self.listeners: list[Listener] = []   # event observers (the MQTT bridge)
        self.goal_id: str | None = None  # the goal being driven to
        self.goal_point: Point2D | None = None
        self.goal_version = 0            # the orders' version of the goal being driven to
        self.planner_mode = "idle"
        self.stop_reason = ""            # why the gates hold the rover still right now ("" = they don't)
        self._stream_check = (0, -math.inf)   # (poses heard, when) at the last stream check
        self._streams_task: asyncio.Task[bool] | None = None
        # what the range gate remembers outlives a goal: the world does not change with the goal
        svc = config.service
        self.vanish = VanishGuard() if svc.hold_vanished else None
        self.range_guard = RangeGuard(config.vehicle.radius_m, svc.range_memory_s) if svc.range_memory_s > 0 else None
        self.vehicle_params: dict[str, float] = {}   # what the autopilot needed read from the vehicle
        self._lifetime_s: float | None = None   # decided by prepare(): see setpoint_lifetime_s
        self._stop_stream: asyncio.Task[None] | None = None   # stop setpoints while engaging (PX4)

    @property
    def drive_vehicle(self) -> VehicleLimits:
        """The configured vehicle as its autopilot lets the service drive it (PX4: no reversing)."""
        return self.autopilot.drivable(self.config.vehicle)

    @property
    def autopilot(self) -> Autopilot:
        """The vehicle's autopilot (known from its first HEARTBEAT, before anything is asked)."""
        ap = self.vehicle.autopilot
        if ap is None:
            raise RunEnded(Outcome.NOT_READY, self.vehicle.autopilot_error or "no autopilot yet")
        return ap

    @property
    def setpoint_lifetime_s(self) -> float:
        """How long every setpoint must be safe to run: the autopilot's own timeout (ArduPilot
        Rover 3 s, PX4 COM_OF_LOSS_T and its failsafe's reaction), or the config's if longer."""
        if self._lifetime_s is None:
            own = self.autopilot.setpoint_lifetime_s(self.vehicle_params)
            asked = self.config.service.setpoint_lifetime_s
            self._lifetime_s = own if asked is None else max(asked, own)
        return self._lifetime_s

    def mode_name(self, mode: int | None) -> str:
        ap = self.vehicle.autopilot
        if ap is not None:
            return ap.mode_name(mode)
        return "unknown" if mode is None else str(mode)

    # --- reporting ------------------------------------------------------------------------------

    def _autopilot_text(self, severity: int, text: str) -> None:
        log.log(logging.WARNING if severity <= M.MAV_SEVERITY_WARNING else logging.INFO, "autopilot: %s", text)

    def event(self, text: str, severity: int = M.MAV_SEVERITY_INFO, once: str | None = None) -> None:
        """Log and tell the ground station (STATUSTEXT 'rover-iba: ...')."""
        if once is not None:
            if once in self._announced:
                return
            self._announced.add(once)
        log.log(logging.WARNING if severity <= M.MAV_SEVERITY_WARNING else logging.INFO, "%s", text)
        if not self.vehicle.closed:
            self.vehicle.say(f"rover-iba: {text}", severity)

    def notify(self, event: str, **fields: Any) -> None:
        """Tell the listeners (the MQTT bridge's event topic) about ``event`` for the current goal."""
        doc = {"goal_id": self.goal_id, "t_s": self.clock.now(), **fields}
        for listener in self.listeners:
            try:
                listener(event, doc)
            except Exception:  # an observer's bug must never reach the control loop
                log.exception("event listener failed")

    # --- start-up -------------------------------------------------------------------------------

    async def unless_stopped(self, aw: Awaitable[T]) -> T:
        """Await ``aw`` unless SIGINT/SIGTERM comes first (then it is cancelled)."""
        work = asyncio.ensure_future(aw)
        stopper = asyncio.create_task(self.stop.wait())
        try:
            await asyncio.wait({work, stopper}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopper.cancel()
        if not work.done():
            work.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await work
            raise RunEnded(Outcome.INTERRUPTED, "interrupted")
        return work.result()

    async def _wait(self, what: str, ready: Callable[[], bool], timeout_s: float,
                    outcome: Outcome = Outcome.NOT_READY) -> None:
        start = self.clock.now()
        next_say = start
        while not ready():
            now = self.clock.now()
            if self.stop.is_set():
                raise RunEnded(Outcome.INTERRUPTED, "interrupted")
            if self.vehicle.closed:
                raise RunEnded(Outcome.LINK_LOST, f"link closed while waiting for {what}")
            if now - start > timeout_s:
                raise RunEnded(outcome, f"gave up waiting for {what} after {timeout_s:g} s")
            if now >= next_say:
                log.info("waiting for %s", what)
                next_say = now + 5.0
            await self.clock.sleep(0.05)

    async def prepare(self) -> None:
        svc = self.config.service
        await self._wait(f"an autopilot HEARTBEAT on {self.vehicle.transport.name}",
                         lambda: self.vehicle.target is not None, svc.autopilot_timeout_s, Outcome.LINK_LOST)
        if self.vehicle.autopilot_system is None:   # auto: listen a little longer, refuse to guess
            await self.clock.sleep(DISCOVERY_S)
            if len(self.vehicle.autopilots) > 1:
                heard = ", ".join(f"system {s} (component {c}, type {t})"
                                  for s, (c, t) in sorted(self.vehicle.autopilots.items()))
                raise RunEnded(Outcome.NOT_READY, f"more than one autopilot heard: {heard}; "
                               "name the rover's with --target-system or [link] autopilot_system")
        assert self.vehicle.target is not None
        sysid, compid = self.vehicle.target
        ap = self.autopilot
        log.info("autopilot %d/%d on %s: %s", sysid, compid, self.vehicle.transport.name, ap.label)
        # ArduPilot sends HEARTBEATs (mode INITIALISING) before its main loop runs and answers
        # commands only from "ArduPilot Ready" on (~2.4 s after power-up, recorded); PX4 says
        # MAV_STATE_UNINIT first (measured)
        await self._wait("the autopilot to finish initialising", lambda: not ap.initialising(self.vehicle.status),
                         svc.ready_timeout_s)
        try:
            ok = await self.vehicle.request_streams(self.stream_rates())
        except LinkError as exc:
            raise RunEnded(Outcome.LINK_LOST, str(exc)) from None
        if not ok:
            log.warning("SET_MESSAGE_INTERVAL refused or unanswered%s", "; asked with REQUEST_DATA_STREAM instead"
                        if ap.stream_fallback else "")
        # ArduPilot: HEARTBEAT at 5 Hz, so a pilot's mode change is seen within 0.2 s (not fatal if refused)
        if ap.heartbeat_interval_us is not None:
            with contextlib.suppress(LinkError):
                await self.vehicle.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT,
                                           ap.heartbeat_interval_us)
        await self._read_vehicle_params(ap)
        if self.drive_vehicle != self.config.vehicle:
            log.warning("%s: the configured vehicle can reverse, but not under %s setpoints: planning without "
                        "reversing", ap.label, ap.mode_name(ap.drive_mode))
        await self._wait(ap.ready_wait, lambda: self.vehicle.ready, svc.ready_timeout_s)
        await self._wait("LOCAL_POSITION_NED and ATTITUDE",
                         lambda: self.vehicle.pose(self.clock.now())[0] is not None, svc.ready_timeout_s)
        await self._wait("range messages (DISTANCE_SENSOR or OBSTACLE_DISTANCE)",
                         lambda: self.vehicle.range_snapshot(self.clock.now()) is not None, svc.ready_timeout_s)
        # every source that streams is heard within one stale period: those are the required ones,
        # any other must earn its place (rover_iba/range_picture.py)
        await self.clock.sleep(svc.stale_s)
        self.vehicle.ranges.seal(self.clock.now())
        if (M.MAVLINK_MSG_ID_DISTANCE_SENSOR in ap.stream_rates(svc.stream_rate_hz)
                and not self.vehicle.ranges.needs_distance_sensor()):
            log.info("a lidar (OBSTACLE_DISTANCE) and no rangefinder: ArduPilot's proximity sectors "
                     "(DISTANCE_SENSOR 10-17) are not used, asked for at %g Hz", SECTORS_UNUSED_HZ)
            with contextlib.suppress(LinkError):
                await self.vehicle.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_DISTANCE_SENSOR,
                                           1e6 / SECTORS_UNUSED_HZ)

    async def _read_vehicle_params(self, ap: Autopilot) -> None:
        """The parameters the autopilot's setpoint rule and encoding need (none for ArduPilot),
        then the setpoint lifetime: the autopilot's own, or the config's when that is longer."""
        for name in ap.vehicle_params:
            try:
                self.vehicle_params[name] = await self.vehicle.read_param(name)
            except LinkError as exc:
                raise RunEnded(Outcome.NOT_READY, f"could not read {name} from the {ap.label} vehicle: {exc}") from None
        for warning in ap.configure(self.vehicle_params):
            self.event(warning, M.MAV_SEVERITY_WARNING)
        own = ap.setpoint_lifetime_s(self.vehicle_params)
        asked = self.config.service.setpoint_lifetime_s
        if asked is not None and asked < own:
            log.warning("[safety] setpoint_lifetime_s %g s is shorter than what %s runs a setpoint for (%g s): "
                        "using %g s", asked, ap.label, own, own)
        self._lifetime_s = None
        if ap.vehicle_params:
            log.info("%s: %s; every setpoint safe for %g s", ap.label,
                     ", ".join(f"{k} {v:g}" for k, v in self.vehicle_params.items()), self.setpoint_lifetime_s)

    def stream_rates(self) -> dict[int, float]:
        rates = self.autopilot.stream_rates(self.config.service.stream_rate_hz)
        if M.MAVLINK_MSG_ID_DISTANCE_SENSOR in rates and not self.vehicle.ranges.needs_distance_sensor():
            rates[M.MAVLINK_MSG_ID_DISTANCE_SENSOR] = SECTORS_UNUSED_HZ
        return rates

    def keep_streams(self, now: float) -> None:
        """A ground station's REQUEST_DATA_STREAM on a shared channel (mavlink-router) resets the
        intervals the service asked for (recorded on ArduPilot 4.7: 20 Hz down to 2 Hz). Every
        STREAM_CHECK_S: if the pose arrives at less than half the rate asked, ask again."""
        count, since = self._stream_check
        if now - since < STREAM_CHECK_S:
            return
        heard = self.vehicle.poses_heard
        self._stream_check = (heard, now)
        rate = (heard - count) / (now - since)
        busy = self._streams_task is not None and not self._streams_task.done()
        # a lost link is the link gate's business: then nothing arrives, whatever the rates
        if count and rate < 0.5 * self.config.service.stream_rate_hz and self.link_ok() and not busy:
            hint = ("(a ground station's stream request? ArduPilot's MAVn_OPTIONS bit 2 ignores them)"
                    if self.autopilot.stream_fallback else "(a busy link?)")
            self.event(f"pose arriving at {rate:.1f} Hz, asked {self.config.service.stream_rate_hz:g}: asking again "
                       + hint, M.MAV_SEVERITY_WARNING, once="streams")
            self._streams_task = asyncio.create_task(self.vehicle.request_streams(self.stream_rates()),
                                                     name="streams again")
            self._streams_task.add_done_callback(lambda t: None if t.cancelled() else t.exception())

    async def resolve_goals(self, spec: GoalSpec) -> list[Point2D]:
        if spec.north_m is not None and spec.east_m is not None:
            return [Point2D(spec.north_m, spec.east_m)]
        origin = await self._origin()
        if spec.lat_deg is not None and spec.lon_deg is not None:
            return [Point2D(*ned_from_latlon(origin[0], origin[1], spec.lat_deg, spec.lon_deg))]
        try:
            points = await self.vehicle.download_mission()
        except LinkError as exc:
            raise RunEnded(Outcome.LINK_LOST, str(exc)) from None
        if not points:
            raise RunEnded(Outcome.USAGE, "the vehicle's mission has no NAV_WAYPOINT after home")
        log.info("mission: %d waypoints", len(points))
        return [Point2D(*ned_from_latlon(origin[0], origin[1], p.lat_deg, p.lon_deg)) for p in points]

    async def _origin(self) -> tuple[float, float]:
        for _ in range(3):
            if self.vehicle.origin is not None:
                return self.vehicle.origin
            await self.vehicle.request_message(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
            await self.clock.sleep(0.5)
        if self.vehicle.origin is None:
            raise RunEnded(Outcome.NOT_READY, "the vehicle did not send GPS_GLOBAL_ORIGIN (needed for lat/lon goals)")
        return self.vehicle.origin

    async def engage(self, confirm: bool = False) -> None:
        """The drive mode (and armed with --arm). ``confirm``: ask for it even if the last
        HEARTBEAT says so and wait for a HEARTBEAT received after the request: when serving, the
        HOLD that ended the previous goal may not be in the HEARTBEAT yet, and a stale "GUIDED"
        would let the next goal start and then read that HOLD as the pilot taking over.
        An autopilot that takes its drive mode only while setpoints stream (PX4's OFFBOARD) gets
        stops for ``prestream_s`` first, and on until the control loop sends its own."""
        try:
            await self._engage(confirm)
        except BaseException:
            self.end_stop_stream()
            raise

    async def _engage(self, confirm: bool) -> None:
        v, ap = self.vehicle, self.autopilot
        drive = ap.drive_mode
        label = ap.mode_name(drive)
        try:
            if confirm or v.mode != drive:
                if ap.prestream_s > 0:
                    self._start_stop_stream()
                    await self.clock.sleep(ap.prestream_s)
                await self._ask_mode(drive)
                if confirm:
                    deadline_s = self.clock.now() + 5.0
                    while not (await v.fresh_heartbeat() and v.mode == drive):
                        if self.clock.now() > deadline_s:
                            raise RunEnded(Outcome.NOT_READY, f"{label} not shown in the HEARTBEAT within 5 s")
        except CommandRejectedError as exc:
            raise RunEnded(Outcome.NOT_READY, str(exc)) from None
        except LinkError as exc:
            raise RunEnded(Outcome.LINK_LOST, str(exc)) from None
        deadline = self.clock.now() + self.config.service.ready_timeout_s
        while self.arm and not v.armed:
            try:
                await v.arm()
                await v.fresh_heartbeat()   # ArduPilot sends no HEARTBEAT of its own on arming
                break
            except CommandRejectedError as exc:
                if self.clock.now() > deadline:
                    raise RunEnded(Outcome.NOT_READY, f"{exc} (see the autopilot's 'Arm:' and 'PreArm:' "
                                   "messages above)") from None
                log.info("arming refused (%s); trying again in 2 s", exc)
                await self.clock.sleep(2.0)
            except LinkError as exc:
                raise RunEnded(Outcome.LINK_LOST, str(exc)) from None
        await self._wait(f"{label} mode in the HEARTBEAT", lambda: v.mode == drive, 5.0)
        if not v.armed:
            log.info("the rover is disarmed: arm it from the ground station (or run with --arm)")
        await self._wait("the rover to be armed", lambda: v.armed, self.config.service.ready_timeout_s)

    async def _ask_mode(self, drive: int) -> None:
        """Ask for the drive mode. An autopilot that takes it only while setpoints stream may
        refuse it if it missed some (a loaded companion computer, a lossy link): the stops go on
        and it is asked again, up to ``MODE_ATTEMPTS`` times in all; a refusal by any other
        autopilot is final."""
        ap = self.autopilot
        attempts = MODE_ATTEMPTS if ap.prestream_s > 0 else 1
        for attempt in range(1, attempts + 1):
            try:
                await self.vehicle.set_mode(drive)
                return
            except CommandRejectedError as exc:
                if attempt == attempts:
                    raise
                self.stats.mode_retries += 1
                log.warning("%s (try %d of %d): streaming stops %.1f s more and asking again",
                            exc, attempt, attempts, ap.prestream_s)
                await self.clock.sleep(ap.prestream_s)

    def _start_stop_stream(self) -> None:
        if self._stop_stream is None or self._stop_stream.done():
            self._stop_stream = asyncio.create_task(self._stream_stops(), name="stop setpoints")

    async def _stream_stops(self) -> None:
        dt = 1.0 / self.config.planner.control_rate_hz
        while not self.vehicle.closed:
            self.vehicle.send_setpoint(STOP)
            await self.clock.sleep(dt)

    def end_stop_stream(self) -> None:
        if self._stop_stream is not None:
            self._stop_stream.cancel()
            self._stop_stream = None

    # --- the loop -------------------------------------------------------------------------------

    async def _next_tick(self, last_t: float, dt: float) -> bool:
        """Sleep to 3/4 of the period, then until a range message arrives (at most 5/4).
        True when a range message released the tick."""
        await self.clock.sleep(last_t + 0.75 * dt - self.clock.now())
        self.vehicle.range_arrived.clear()
        left = last_t + 1.25 * dt - self.clock.now()
        if left > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.vehicle.range_arrived.wait(), self.clock.wall(left))
        return self.vehicle.range_arrived.is_set()

    def _gates(self, version: int, vehicle: VehicleLimits) -> tuple[Pipeline, LifetimeGate]:
        """The tick's gates for one goal, in the order docs/reliability.md lists them, for
        ``vehicle`` as it is driven (:attr:`drive_vehicle`)."""
        svc, planner = self.config.service, self.config.planner
        gates: list[Gate] = [
            OrdersGate(self.orders, version, self),
            LinkGate(svc.link_timeout_s, svc.link_lost_exit_s, svc.stale_s, self),
            PilotGate(self.autopilot),
            StallGate(svc.link_timeout_s, svc.stale_s, self),
            StaleGate(svc.stale_s, self),
            PauseGate(self.orders, self),
            PoseGate(PoseCheck(vehicle.max_speed_mps, svc.pose_jump_margin_m, svc.pose_freeze_s), self),
            RangeGate(self, self.range_guard, self.vanish),
        ]
        lifetime = LifetimeGate(self.setpoint_lifetime_s, vehicle.radius_m, planner.min_margin_m,
                                vehicle.max_decel_mps2, body=car_body(vehicle))
        return Pipeline(gates), lifetime

    async def drive_to(self, goal: Point2D, goal_id: str | None = None,
                       version: int | None = None) -> Outcome | None:
        """Drive to ``goal``: the outcome, or None when the orders withdrew the goal (``hold``).
        While serving, ``version`` is the orders' version this goal came with: any change since
        (a new goal, or none) is acted on at the first tick, before a single setpoint, and at
        every tick after, whatever the state of the data; ``stop``/``resume`` pause it.

        Each tick: one :class:`Tick` of the vehicle's state, the gates (rover_iba/gates/), the
        planner, the command-lifetime bound, one setpoint. The planner's clock runs only while it
        drives: time the gates held the rover still is not the planner's to count as a stall."""
        v, ap, drivable = self.vehicle, self.autopilot, self.drive_vehicle
        planner = make_planner(self.planner_name, drivable, self.config.planner,
                               setpoint_lifetime_s=self.setpoint_lifetime_s)
        now = self.clock.now()
        pose, _ = v.pose(now)
        assert pose is not None
        planner.reset(pose, goal)
        version = self.orders.version if version is None else version
        self.goal_id, self.goal_point, self.goal_version = goal_id, goal, version
        self.event(f"driving to N{goal.x_m:.1f} E{goal.y_m:.1f} ({self.planner_name})")
        pipeline, lifetime = self._gates(version, drivable)
        dt = 1.0 / self.config.planner.control_rate_hz
        last_t = now - dt
        last_pose = pose
        mode = ""
        squeeze = SqueezeLog(self.config.planner.follow_margin_m, self.config.planner.min_margin_m)
        commanded_mps = 0.0
        held_s = 0.0   # time the gates stopped the rover: the planner's clock stands still
        try:
            while True:
                released_by_range = await self._next_tick(last_t, dt)
                released_perf = v.range_arrived_perf      # the range that released it, before the drain's
                v.drain()                                 # every frame in hand, before it is judged
                self.end_stop_stream()                    # from here on the loop streams its own
                now = self.clock.now()
                late_s, last_t = now - last_t, now
                self.stats.ticks += 1
                if self.stop.is_set():
                    return Outcome.INTERRUPTED
                self.keep_streams(now)
                tick = self._tick(now, late_s, commanded_mps)
                verdict = pipeline.run(tick)
                new_goal = pipeline.take_goal()
                if new_goal is not None:
                    goal, self.goal_id, self.goal_version = new_goal.point, new_goal.goal_id, new_goal.version
                    self.goal_point = goal
                if isinstance(verdict, End):
                    if verdict.outcome is None:           # the orders withdrew the goal
                        if not v.closed:
                            v.send_setpoint(STOP)
                        return None
                    raise RunEnded(Outcome(verdict.outcome), verdict.message)
                if isinstance(verdict, Stop):
                    if not v.closed:
                        v.send_setpoint(STOP)
                    commanded_mps = 0.0
                    held_s += late_s
                    self.stop_reason = verdict.reason
                    if verdict.reason == "paused":
                        self.planner_mode = "paused"
                    continue
                self.stop_reason = ""
                assert tick.pose is not None and tick.ranges is not None
                pose = tick.pose
                if pipeline.replan:                       # a new goal, a resume, a pose jump
                    planner.reset(pose, goal)
                    pipeline.planned()
                    mode = ""
                    squeeze.reset()
                scan = verdict.scan if verdict.scan is not None else tick.ranges.scan
                cmd = planner.step(Observation(now - held_s, pose, scan))
                # on the planner's clock (stopped while the gates hold the rover), the scan it saw
                said = squeeze.update(now - held_s, cmd.squeezing, pose, nearest_m(scan) if cmd.squeezing else None)
                if said is not None:
                    log.info("%s", said)
                if cmd.status is PlanStatus.RUNNING:
                    cmd = lifetime.bound(cmd, scan, max(tick.pose_age_s, now - tick.ranges.oldest_t_s))
                    runnable = ap.runnable(cmd)
                    if runnable != cmd:
                        self.stats.unrunnable += 1
                        cmd = runnable
                    v.send_setpoint(ap.wire(drivable, cmd))   # e.g. ArduPilot's car: the rate it needs
                    if released_by_range and released_perf is not None:
                        self.stats.latency_ms.append((time.perf_counter() - released_perf) * 1000.0)
                else:
                    v.send_setpoint(STOP)
                commanded_mps = cmd.speed_mps if cmd.status is PlanStatus.RUNNING else 0.0
                self.stats.path_length_m += math.hypot(pose.x_m - last_pose.x_m, pose.y_m - last_pose.y_m)
                last_pose = pose
                self.planner_mode = cmd.mode
                if cmd.mode != mode:
                    self._announce_mode(mode, cmd.mode)
                    mode = cmd.mode
                if cmd.status is PlanStatus.REACHED:
                    self.event(f"goal reached (N{goal.x_m:.1f} E{goal.y_m:.1f})")
                    self.notify("reached", x_m=goal.x_m, y_m=goal.y_m)
                    return Outcome.REACHED
                if cmd.status is PlanStatus.UNREACHABLE:
                    reason = cmd.note or "no way found"
                    self.event(f"goal unreachable: {reason}", M.MAV_SEVERITY_WARNING)
                    self.notify("unreachable", reason=reason)
                    return Outcome.UNREACHABLE
        finally:
            self.planner_mode = "idle"
            self.stop_reason = ""
            self.stats.absorb(pipeline, lifetime)
            if self._streams_task is not None:
                self._streams_task.cancel()

    def _tick(self, now: float, late_s: float, commanded_mps: float) -> Tick:
        v = self.vehicle
        pose, pose_age = v.pose(now)
        return Tick(now_s=now, late_s=late_s, link_age_s=v.link_age_s(now), link_closed=v.closed, mode=v.mode,
                    armed=v.armed, pose=pose, pose_age_s=pose_age, pose_t_s=v.pose_t_s,
                    pose_boot_ms=v.pose_boot_ms, latest_boot_ms=v.latest_boot_ms, ranges=v.range_snapshot(now),
                    commanded_mps=commanded_mps)

    # --- the gates' Announcer -------------------------------------------------------------------

    def say(self, text: str, severity: int, once: str | None = None) -> None:
        self.event(text, severity, once)

    def forget(self, once: str) -> None:
        self._announced.discard(once)

    def said(self, once: str) -> bool:
        return once in self._announced

    def _announce_mode(self, old: str, new: str) -> None:
        if new.startswith("follow"):
            side = "left" if "left" in new else "right"
            self.event(f"obstacle met, following {side}")
            self.notify("obstacle", side=side, nearest_m=self.nearest_obstacle_m())
        elif old.startswith("follow") and new == "motion_to_goal":
            self.event("leaving the obstacle toward the goal")

    async def run(self, spec: GoalSpec) -> Outcome:
        start = self.clock.now()
        outcome = Outcome.REACHED
        try:
            make_planner(self.planner_name, self.config.vehicle, self.config.planner,
                         setpoint_lifetime_s=self.config.service.setpoint_lifetime_s or 0.0)  # fails early
            await self.unless_stopped(self.prepare())
            goals = await self.unless_stopped(self.resolve_goals(spec))
            await self.unless_stopped(self.engage())
            self.event(f"started with {self.planner_name}, {len(goals)} goal(s)")
            for goal in goals:
                t_drive = self.clock.now()
                try:
                    result = await self.drive_to(goal)
                    outcome = Outcome.INTERRUPTED if result is None else result
                finally:
                    self.stats.drive_s += self.clock.now() - t_drive
                if outcome is not Outcome.REACHED:
                    break
                self.stats.goals_reached += 1
            self.stats.message = {Outcome.REACHED: "goal reached", Outcome.UNREACHABLE: "goal unreachable",
                                  Outcome.INTERRUPTED: "interrupted"}.get(outcome, outcome.name.lower())
        except RunEnded as end:
            outcome = end.outcome
            self.stats.message = end.message
            if outcome is Outcome.PILOT_OVERRIDE:
                self.event(end.message, M.MAV_SEVERITY_WARNING)
        except ConfigError as exc:
            outcome, self.stats.message = Outcome.USAGE, str(exc)
        except Exception as exc:  # a bug must still end in a stop, HOLD and one line, not a moving rover
            log.exception("unexpected error")
            outcome, self.stats.message = Outcome.NOT_READY, f"unexpected error: {exc!r}"
        finally:
            await self.finish(outcome)
        self.stats.outcome = outcome.name.lower()
        self.stats.time_s = self.clock.now() - start
        self.stats.collect_drops(self.vehicle)
        return outcome

    def link_ok(self) -> bool:
        v = self.vehicle
        return not v.closed and v.link_age_s(self.clock.now()) <= self.config.service.link_timeout_s

    def nearest_obstacle_m(self) -> float | None:
        snap = self.vehicle.range_snapshot(self.clock.now())
        return None if snap is None else nearest_m(snap.scan)

    async def finish(self, outcome: Outcome) -> None:
        """Zero velocity, and HOLD (PX4: AUTO.LOITER) unless the pilot chose a mode or the link is
        gone. The mode is checked on a fresh HEARTBEAT first, so a pilot's last-moment change is
        never overridden."""
        v = self.vehicle
        ap = v.autopilot
        if v.closed or v.target is None or ap is None or outcome in (Outcome.PILOT_OVERRIDE, Outcome.LINK_LOST):
            self.end_stop_stream()
            return
        if v.mode != ap.drive_mode:
            self.end_stop_stream()
            return
        v.send_setpoint(STOP)
        if ap.prestream_s > 0:
            self._start_stop_stream()   # PX4 leaves OFFBOARD by its failsafe if the stream stops first
        try:
            if outcome is Outcome.USAGE or not await v.fresh_heartbeat() or v.mode != ap.drive_mode:
                return
            await asyncio.wait_for(v.set_mode(ap.hold_mode), self.clock.wall(3.0))
            log.info("mode %s", ap.mode_name(ap.hold_mode))
        except (LinkError, CommandRejectedError, TimeoutError) as exc:
            log.warning("could not switch to %s: %s", ap.mode_name(ap.hold_mode), exc)
        finally:
            self.end_stop_stream()


def write_stats(path: Path, stats: RunStats) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(stats.to_json() + "\n", encoding="utf-8")
