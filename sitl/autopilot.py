"""The simulated ArduPilot Rover flight controller, sans-IO.

:class:`Autopilot` holds the vehicle (pose from :mod:`rover_iba.kinematics`, ranges from
:mod:`rover_iba.sensing`), its mode, arming state, parameters, mission and per-link stream
rates. The transport shell (:mod:`sitl.server`) calls :meth:`handle` for every message that
arrives, :meth:`step` to advance simulated time, and :meth:`stream` to collect what a link is
due to receive; everything the autopilot says lands in :attr:`outbox` as (link or None for
all links, message, component id). Nothing here knows about sockets or the wall clock.

Behaviour follows ArduPilot Rover 4.7's source and what a genuine ArduRover 4.7 SITL was
recorded doing (``tests/fixtures/ardupilot-rover-4.7.json``, ``sitl/rigs/record_ardupilot.py``):
boot in INITIALISING, messages handled from "ArduPilot Ready" on, "EKF3 IMU0 origin set", "EKF3
IMU0 is using GPS"; any mode accepted while disarmed, armed ones checked (``sitl/checks.py``);
GUIDED targets ignored outside GUIDED or without an origin, and a velocity, heading or turn-rate
target dropped after a fixed 3 s with "target not received last 3secs, stopping"
(``Rover/mode_guided.cpp``: Rover has no GUID_TIMEOUT); every COMMAND_LONG/COMMAND_INT addressed
to us answered with COMMAND_ACK, the SET_MODE message with none; parameters written as
``GCS_Param.cpp`` does (no range check, unknown names and non-finite values dropped silently);
proximity re-streamed as ``AP_Proximity`` does (``sitl/proximity.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from rover_iba.config import RoverConfig
from rover_iba.errors import ConfigError
from rover_iba.kinematics import VehicleState, step_vehicle
from rover_iba.mavlink.codec import (
    GuidedTarget,
    TargetKind,
    bearing_orientation,
    guided_target_from_global,
    guided_target_from_local,
)
from rover_iba.mavlink.dialect import FORCE_ARM_MAGIC, MAVMessage, RoverMode, mavlink
from rover_iba.mavlink.geodesy import latlon_from_ned
from rover_iba.sensing import RangeSimulator
from rover_iba.types import Pose2D, RangeScan, wrap_angle
from rover_iba.world import World
from sitl.checks import Failsafes, arming_failures, can_enter
from sitl.mission import MissionItem, MissionStore
from sitl.modes import SIMULATED
from sitl.params import MAV_OPTIONS_ENFORCE_GCS_SYSID, PRX_TYPE_MAVLINK, PRX_TYPE_SITL, ParamStore, param_type
from sitl.proximity import Proximity
from sitl.sensor_faults import SensorFaults
from sitl.streams import StreamSchedule
from sitl.telemetry import BUILDERS as _BUILDERS
from sitl.telemetry import obstacle_distance
from sitl.telemetry_extra import BUILDERS as _EXTRA_BUILDERS

M = mavlink
SIMULATED_MODES = SIMULATED
GUIDED_TIMEOUT_MS = 3000        # Rover/mode_guided.cpp: "target not received last 3secs, stopping"
MAX_EARLY_MESSAGES = 2000       # held until "ArduPilot Ready", as ArduPilot's port buffers hold them
BANNER = "ArduRover V4.7.0-dev (rover-iba-sitl)"   # AP_FWVersion fw_string: "ArduRover V4.7.0-dev (2598e9d4)"
FORCE_ARM_MAGIC_ALT = 2989      # GCS_Common.cpp magic_force_arm_value (21196 also disarms by force)
FTP_NAK = 129
FTP_ERR_FILE_NOT_FOUND = 10
HEADING_GAIN_PER_S = 2.5  # turn rate per radian of heading error (steering controller stand-in)


@dataclass(frozen=True)
class BootTimes:
    """Simulated seconds after power-on. ``like_ardupilot``: as a genuine ArduRover 4.7 SITL
    was recorded (tests/fixtures/ardupilot-rover-4.7.json; three runs at speedup 10 agreed
    within 0.05 s): messages handled and streams from 2.4 s, EKF_STATUS_REPORT flags 1024 then
    0 (5.4 s) then 167 (6.05 s), a GPS fix at 10.05 s, LOCAL_POSITION_NED (zeros) from 11.05 s,
    the origin at 19.84 s, arming possible from ~24 s, the EKF on GPS at 42.07 s."""

    ready_s: float = 2.0
    ekf_init_s: float = 2.5
    aligned_s: float = 3.0
    gps_fix_s: float = 3.0
    local_position_s: float = 3.5
    origin_s: float = 4.0
    imu_settled_s: float = 4.0
    gps_s: float = 6.0

    @classmethod
    def like_ardupilot(cls) -> BootTimes:
        return cls(2.4, 5.43, 6.05, 10.05, 11.05, 19.84, 24.0, 42.07)


@dataclass
class Counters:
    handled: int = 0
    ignored_not_for_us: int = 0
    ignored_sysid: int = 0
    handler_errors: int = 0
    setpoints_accepted: int = 0
    setpoints_ignored: int = 0
    commands: int = 0
    collisions: int = 0
    guided_timeouts: int = 0


@dataclass
class LinkState:
    schedule: StreamSchedule = field(default_factory=StreamSchedule)
    proximity_ever_valid: set[int] = field(default_factory=set)   # GCS_MAVLINK::proximity_ever_valid_bitmask


Outgoing = tuple[int | None, MAVMessage, int]


class Autopilot:
    def __init__(self, world: World, config: RoverConfig, params: ParamStore | None = None,
                 boot: BootTimes | None = None, seed: int = 1, lidar_rate_hz: float = 10.0,
                 faults: SensorFaults | None = None) -> None:
        self.world = world
        self.config = config
        self.solids = world.solids
        self.params = params or ParamStore()
        self.boot = boot or BootTimes()
        self.seed = seed
        self.lidar_rate_hz = lidar_rate_hz
        self.faults = faults or SensorFaults()   # what the sensors report wrong (sitl/sensor_faults.py)
        self.sensors = RangeSimulator(config.sensors)
        self.sensor_kind = sensor_kind(config)
        saved = self.params.saved_extra().get("mission")
        items: list[MissionItem] | None = None
        if isinstance(saved, list):
            try:
                items = [MissionItem.from_json(d) for d in saved]
            except ValueError as exc:
                self.params.load_errors.append(f"stored mission ignored: {exc}")
        self.mission = MissionStore(items)
        self.links: dict[int, LinkState] = {}
        self.outbox: list[Outgoing] = []
        self.counters = Counters()
        self.events: list[str] = []  # STATUSTEXTs, for logs and tests
        self._reset_vehicle()

    # --- life cycle -----------------------------------------------------------------------------

    def _reset_vehicle(self) -> None:
        w = self.world
        self.system_id = int(self.params["MAV_SYSID"])
        self.t_us = 0        # the clock, whole microseconds (as ArduPilot's micros()): no drift
        self.t_s = 0.0       # the same in seconds, for everything else
        self.state = VehicleState(Pose2D(w.start.x_m, w.start.y_m, w.start.yaw_rad))
        self.mode = RoverMode.INITIALISING
        self.armed = False
        self.ready = self.origin_set = self.gps_used = False
        self.ekf_failsafe = False
        self.target: GuidedTarget | None = None
        self.target_t_us = 0   # when the target came, on the clock (t_us)
        self.in_contact = False
        self.rng = np.random.default_rng(self.seed)
        self._scan: RangeScan | None = None
        self._scan_t = -1.0
        self._next_lidar_t = 0.0
        self._early: list[tuple[int, MAVMessage, bool | None]] = []
        self.checks = Failsafes()
        self.proximity = Proximity()
        for state in self.links.values():
            state.proximity_ever_valid.clear()

    def reboot(self) -> None:
        self._reset_vehicle()
        self.say(M.MAV_SEVERITY_INFO, "Rebooting")

    @property
    def failsafe_gcs(self) -> bool:
        return self.checks.gcs_triggered

    @property
    def imu_settled(self) -> bool:
        return self.t_s >= self.boot.imu_settled_s

    def proximity_ok(self) -> bool:
        """The proximity sensor has data (or none is configured): "PRX1: No Data" otherwise."""
        return int(self.params["PRX1_TYPE"]) == 0 or self.proximity.healthy(self.t_s)

    def link_opened(self, link: int) -> None:
        self.links[link] = LinkState()

    def link_closed(self, link: int) -> None:
        self.links.pop(link, None)
        self.mission.forget_link(link)

    # --- helpers -------------------------------------------------------------------------------

    @property
    def target_t_s(self) -> float:
        return self.target_t_us / 1e6

    @property
    def time_boot_ms(self) -> int:
        return (self.t_us // 1000) & 0xFFFFFFFF

    @property
    def pose(self) -> Pose2D:
        return self.state.pose

    @property
    def yaw_rate_radps(self) -> float:
        return self.state.yaw_rate_radps

    @property
    def home_alt_m(self) -> float:
        return self.world.home.alt_m

    def latlon(self, north_m: float, east_m: float) -> tuple[float, float]:
        return latlon_from_ned(self.world.home.lat_deg, self.world.home.lon_deg, north_m, east_m)

    def say(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every link; longer than 50 bytes goes in MAVLink 2 chunks (id, chunk_seq)."""
        self.events.append(text)
        raw = text.encode("utf-8", "replace")
        if len(raw) <= 50:
            self.outbox.append((None, M.MAVLink_statustext_message(severity, raw), 1))
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # a short (here empty) chunk marks the end
        for seq, chunk in enumerate(chunks):
            self.outbox.append((None, M.MAVLink_statustext_message(severity, chunk, self._text_id, seq), 1))

    def send(self, link: int | None, msg: MAVMessage) -> None:
        self.outbox.append((link, msg, 1))

    def speed_cap_mps(self) -> float:
        """GUIDED speed cap: WP_SPEED alone (``Mode::get_speed_default``); CRUISE_SPEED is the
        throttle feed-forward calibration, not a cap."""
        return max(self.params["WP_SPEED"], 0.0)

    def prearm_failure(self) -> str | None:
        """The first reason arming would fail, as the periodic report says it, or None."""
        failures = arming_failures(self) if self.ready else ["System not initialised"]
        return f"PreArm: {failures[0]}" if failures else None

    def reported_pose(self) -> tuple[Pose2D, float]:
        """Pose and speed as the EKF reports them (the truth, unless a pose fault is active)."""
        return self.faults.pose(self.pose, self.state.speed_mps, self.t_s)

    def scan(self) -> RangeScan:
        """The range picture the sensors report at the current simulated instant (cast at most
        once per step; sensor faults applied)."""
        if self._scan is None or self._scan_t != self.t_s:
            self._scan = self.faults.scan(self.sensors.scan(self.solids, self.pose, self.rng), self.t_s, self.rng)
            self._scan_t = self.t_s
        return self._scan

    # --- time ----------------------------------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """Advance simulated time by dt_s: boot, failsafes, guided control, motion, contacts."""
        self.t_us += round(dt_s * 1e6)
        self.t_s = self.t_us / 1e6
        self._boot_progress()
        self._guided_timeout()
        self.checks.step(self)
        self._proximity_step()
        speed_cmd, rate_cmd = self._control()
        before = self.state
        self.state = step_vehicle(self.state, speed_cmd, rate_cmd, dt_s, self.config.vehicle, self.solids)
        if self.state.collided:
            if not self.in_contact:
                self.counters.collisions += 1
                p = self.state.pose
                self.say(M.MAV_SEVERITY_CRITICAL, f"SIM: collision at N{p.x_m:.1f} E{p.y_m:.1f}, stopped")
            self.in_contact = True
            if self.target is not None and self.target.kind is not TargetKind.TURN_RATE_SPEED:
                self.target = None
            # stay where the body was last clear, at rest, free to back away next step
            self.state = VehicleState(self.state.pose, 0.0, 0.0, False, self.state.clearance_m)
            self.collided_this_step = True
        else:
            moved = self.state.pose != before.pose
            if moved:
                self.in_contact = False
            self.collided_this_step = False
        for link, msg in self.mission.tick(self.t_s):
            self.send(link, msg)
        if (self.sensor_kind == "lidar" and self.ready and self.t_s + 1e-9 >= self._next_lidar_t
                and self.lidar_rate_hz > 0):
            self._next_lidar_t = self.t_s + 1.0 / self.lidar_rate_hz
            self._lidar_bridge()

    def _lidar_bridge(self) -> None:
        """The emulated lidar bridge (component 158): its OBSTACLE_DISTANCE goes to every link
        and, as it would over a serial port, into the proximity library. With ``PRX1_TYPE 2``
        the bridge is off: a client is the bridge then."""
        prx_type = int(self.params["PRX1_TYPE"])
        if prx_type == PRX_TYPE_MAVLINK:
            return
        msg = obstacle_distance(self)
        if msg is None:
            return
        if prx_type == PRX_TYPE_SITL:
            self.proximity.obstacle_distance(msg, self.t_s)
        self.outbox.append((None, msg, M.MAV_COMP_ID_PERIPHERAL))

    def _boot_progress(self) -> None:
        b = self.boot
        if not self.ready and self.t_s >= b.ready_s:
            self.ready = True
            initial = int(self.params["INITIAL_MODE"])
            # ArduPilot enters INITIAL_MODE disarmed, where every mode is allowed (GUIDED too)
            self._enter_mode(RoverMode(initial) if initial in {m.value for m in SIMULATED_MODES} else RoverMode.MANUAL)
            self.say(M.MAV_SEVERITY_INFO, "ArduPilot Ready")
            early, self._early = self._early, []
            for link, msg, local in early:
                self.handle(link, msg, local)
        if self.ready and not self.origin_set and self.t_s >= b.origin_s:
            self.origin_set = True
            h = self.world.home
            self.mission.set_home(h.lat_deg, h.lon_deg, h.alt_m)
            self.say(M.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")
            self.send(None, self.home_position())
            self.send(None, self.gps_global_origin())
        if self.origin_set and not self.gps_used and self.t_s >= b.gps_s:
            self.gps_used = True
            self.say(M.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
            self.say(M.MAV_SEVERITY_INFO, "AHRS: EKF3 active")

    def _guided_timeout(self) -> None:
        """Rover/mode_guided.cpp: a heading/speed or turn-rate/speed target older than 3 s is
        dropped and the rover stops; position targets never time out. Judged in whole
        milliseconds of an integer clock, as ArduPilot's millis() does: seconds summed 0.02 at
        a time drift in their last bits, and a float comparison fired after 3.00 s at some
        times of the run and 3.02 s at others."""
        age_ms = self.t_us // 1000 - self.target_t_us // 1000
        if (self.target is not None and self.target.kind is not TargetKind.POSITION
                and self.mode is RoverMode.GUIDED and age_ms > GUIDED_TIMEOUT_MS):
            self.target = None
            self.counters.guided_timeouts += 1
            self.say(M.MAV_SEVERITY_WARNING, "target not received last 3secs, stopping")

    def _proximity_step(self) -> None:
        """Feed the proximity library from the simulator's own sensor (``PRX1_TYPE 10``); with
        ``PRX1_TYPE 2`` only what clients send feeds it (``_on_proximity_input``)."""
        prx = self.proximity
        if (int(self.params["PRX1_TYPE"]) == PRX_TYPE_SITL and self.sensor_kind == "proximity"
                and not self.faults.ranges_stopped(self.t_s)):
            scan = self.scan()
            prx.own_sensor([float(r) for r in scan.range_m], float(np.min(scan.min_range_m)),
                           float(np.max(scan.max_range_m)), self.t_s)
        prx.update(self.t_s)

    def change_mode(self, mode: RoverMode, reason: str) -> bool:
        """``Rover::set_mode`` for the failsafes (no texts of its own)."""
        if mode is self.mode:
            return True
        if mode not in SIMULATED_MODES or not can_enter(self, mode):
            return False
        self._enter_mode(mode)
        return True

    def disarm(self) -> None:
        if self.armed:
            self.armed = False
            self.say(M.MAV_SEVERITY_INFO, "Throttle disarmed")
            if self.ekf_failsafe:
                self.ekf_failsafe = False
                self.say(M.MAV_SEVERITY_CRITICAL, "EKF failsafe cleared")

    def _control(self) -> tuple[float, float]:
        """(speed, turn rate) demanded of the motors now."""
        if not self.armed or self.mode is not RoverMode.GUIDED or self.target is None:
            return 0.0, 0.0
        t = self.target
        yaw = self.pose.yaw_rad
        max_rate = self.config.vehicle.max_yaw_rate_radps
        if t.kind is TargetKind.TURN_RATE_SPEED:
            return t.speed_mps, t.yaw_rate_radps
        if t.kind is TargetKind.HEADING_SPEED:
            heading = t.heading_rad if t.speed_mps >= 0 else wrap_angle(t.heading_rad + math.pi)
            err = wrap_angle(heading - yaw)
            rate = max(-max_rate, min(max_rate, HEADING_GAIN_PER_S * err))
            return t.speed_mps * self._turn_slowdown(err), rate
        dx, dy = t.north_m - self.pose.x_m, t.east_m - self.pose.y_m
        dist = math.hypot(dx, dy)
        if dist <= max(self.params["WP_RADIUS"], 0.05):
            self.target = None   # GUIDED stays put and says so with MISSION_ITEM_REACHED (Rover/mode_guided.cpp)
            self.send(None, M.MAVLink_mission_item_reached_message(0))
            return 0.0, 0.0
        err = wrap_angle(math.atan2(dy, dx) - yaw)
        rate = max(-max_rate, min(max_rate, HEADING_GAIN_PER_S * err))
        speed = min(self.speed_cap_mps(), max(0.2, dist)) * self._turn_slowdown(err)
        return speed, rate

    def _turn_slowdown(self, err: float) -> float:
        """A skid-steer rover pivots toward a far-off heading; a car cannot turn without moving, so
        it keeps its speed and turns at the lock (the genuine SITL car reached a heading 90 degrees
        off in 4.6 s at 0.44 m/s: tests/fixtures/ardupilot-rover-car-steering.json)."""
        return 1.0 if self.config.vehicle.is_car else max(0.0, math.cos(err))

    # --- incoming ------------------------------------------------------------------------------

    def _for_us(self, msg: MAVMessage) -> bool:
        """Without the router's word (the in-process harness): for system 0 or ours, component
        0 or the autopilot's."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.system_id) and tc in (0, 1)

    def _trusted(self, msg: MAVMessage) -> bool:
        """``GCS_MAVLINK::accept_packet``: with MAV_OPTIONS bit 0, only our own system, the
        ground station (MAV_GCS_SYSID) and radios (RADIO, RADIO_STATUS) are listened to."""
        if not int(self.params["MAV_OPTIONS"]) & MAV_OPTIONS_ENFORCE_GCS_SYSID:
            return True
        src = msg.get_srcSystem()
        return (src in (int(self.params["MAV_GCS_SYSID"]), self.system_id)
                or msg.get_msgId() in (M.MAVLINK_MSG_ID_RADIO, M.MAVLINK_MSG_ID_RADIO_STATUS))

    def handle(self, link: int, msg: MAVMessage, local: bool | None = None) -> None:
        """One message from a client on a link. ``local``: the router's verdict (ArduPilot's
        MAVLink_routing: process it here?); None: judge by the target fields alone."""
        if not self.ready:
            if len(self._early) < MAX_EARLY_MESSAGES:
                self._early.append((link, msg, local))   # ArduPilot reads its ports from the main loop on
            return
        self.counters.handled += 1
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        if handler is None:
            return
        if not (self._for_us(msg) if local is None else local):
            self.counters.ignored_not_for_us += 1
            return
        if not self._trusted(msg):
            self.counters.ignored_sysid += 1
            return
        try:
            handler(self, link, msg)
        except (ValueError, TypeError, OverflowError, KeyError, IndexError):
            # a field pymavlink let through that no handler can use; never fatal
            self.counters.handler_errors += 1

    def _on_heartbeat(self, link: int, msg: MAVMessage) -> None:
        """Any HEARTBEAT from MAV_GCS_SYSID counts as the ground station (GCS_Common.cpp)."""
        if msg.get_srcSystem() == int(self.params["MAV_GCS_SYSID"]):
            self.checks.gcs_heartbeat(self.t_s)

    def _on_proximity_input(self, link: int, msg: MAVMessage) -> None:
        """DISTANCE_SENSOR / OBSTACLE_DISTANCE from a companion, for ``PRX1_TYPE 2``."""
        if int(self.params["PRX1_TYPE"]) != PRX_TYPE_MAVLINK:
            return
        if msg.get_type() == "DISTANCE_SENSOR":
            self.proximity.distance_sensor(msg, self.t_s)
        else:
            self.proximity.obstacle_distance(msg, self.t_s)

    def _peer(self, msg: MAVMessage) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _ack(self, link: int, msg: MAVMessage, command: int, result: int) -> None:
        src_sys, src_comp = self._peer(msg)
        self.send(link, M.MAVLink_command_ack_message(command, result, 0, 0, src_sys, src_comp))

    def _on_command(self, link: int, msg: MAVMessage) -> None:
        self.counters.commands += 1
        if msg.get_type() == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        try:
            result = self._command(link, msg, int(msg.command), p)
        except (ValueError, TypeError, OverflowError, KeyError, IndexError):
            result = int(M.MAV_RESULT_FAILED)  # still answered: every command gets its ACK
        self._ack(link, msg, int(msg.command), result)

    def _command(self, link: int, msg: MAVMessage, cmd: int, p: tuple[float, ...]) -> int:
        handler = self._commands.get(cmd)
        if handler is None:
            return int(M.MAV_RESULT_UNSUPPORTED)
        used = self._command_params.get(cmd, 2)
        if not all(math.isfinite(v) for v in p[:used]):
            return int(M.MAV_RESULT_DENIED)
        return handler(self, link, msg, p)

    def _cmd_set_mode(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return int(M.MAV_RESULT_DENIED)
        return self.set_mode(p[1])

    def set_mode(self, number: float) -> int:
        """``Rover::set_mode`` from a ground station: ACCEPTED or FAILED. Disarmed, any mode is
        accepted whatever the EKF; armed, a mode that needs a position refuses without one."""
        if not (0 <= number < 256) or number != int(number):
            return int(M.MAV_RESULT_DENIED)
        try:
            mode = RoverMode(int(number))
        except ValueError:
            return int(M.MAV_RESULT_FAILED)
        if mode is self.mode:
            return int(M.MAV_RESULT_ACCEPTED)
        if mode is RoverMode.INITIALISING:
            return int(M.MAV_RESULT_FAILED)
        if mode not in SIMULATED_MODES:
            self.say(M.MAV_SEVERITY_WARNING, f"Mode change to {mode.name} failed: not simulated")
            return int(M.MAV_RESULT_FAILED)
        if not can_enter(self, mode):
            self.say(M.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return int(M.MAV_RESULT_FAILED)
        self._enter_mode(mode)
        return int(M.MAV_RESULT_ACCEPTED)

    def _enter_mode(self, mode: RoverMode) -> None:
        if mode != self.mode:
            self.target = None
            self.mode = mode
            self.outbox.extend((None, m, 1) for m in _BUILDERS[M.MAVLINK_MSG_ID_HEARTBEAT](self) or ())
        self.mode = mode   # Rover::set_mode sends a HEARTBEAT on every channel at once

    def _cmd_arm(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        """``GCS_MAVLINK::handle_command_component_arm_disarm`` and ``AP_Arming::arm``."""
        if p[0] == 0.0:
            self.disarm()
            return int(M.MAV_RESULT_ACCEPTED)
        if p[0] != 1.0:
            return int(M.MAV_RESULT_UNSUPPORTED)
        if self.armed:
            return int(M.MAV_RESULT_ACCEPTED)
        forced = p[1] in (FORCE_ARM_MAGIC, FORCE_ARM_MAGIC_ALT)
        failures = [] if forced else arming_failures(self)
        if failures:
            for why in failures:
                self.say(M.MAV_SEVERITY_CRITICAL, f"Arm: {why}")
            return int(M.MAV_RESULT_FAILED)
        self.armed = True
        self.faults.armed(self.t_s)
        if not forced and int(self.params["ARMING_CHECK"]) == 0:
            self.say(M.MAV_SEVERITY_WARNING, "Warning: Arming Checks Disabled")
        self.say(M.MAV_SEVERITY_INFO, "Throttle armed")
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_set_interval(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        """``GCS_MAVLINK::set_message_interval``: -1 off, 0 default, other negatives DENIED; a
        message ArduPilot does not send (OBSTACLE_DISTANCE among them) DENIED with its SITL text."""
        if not _message_id(p[0]) or (p[1] < 0 and p[1] != -1):
            return int(M.MAV_RESULT_DENIED)
        ok = self.links.setdefault(link, LinkState()).schedule.set_interval(int(p[0]), p[1])
        if not ok:
            self.say(M.MAV_SEVERITY_INFO, f"No ap_message for mavlink id ({int(p[0])})")
        return int(M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED)

    def _cmd_get_interval(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        if not _message_id(p[0]):
            return int(M.MAV_RESULT_DENIED)
        sched = self.links.setdefault(link, LinkState()).schedule
        self.send(link, M.MAVLink_message_interval_message(int(p[0]), sched.interval_us(int(p[0]))))
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_request_message(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        if not _message_id(p[0]):
            return int(M.MAV_RESULT_DENIED)
        built = self.build(int(p[0]))
        if built is None:
            return int(M.MAV_RESULT_DENIED) if int(p[0]) not in _BUILDABLE else int(M.MAV_RESULT_FAILED)
        for m in built:
            self.send(link, m)
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_banner(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        """MAV_CMD_DO_SEND_BANNER: the firmware string (ArduPilot's carries its git hash where
        this one says what it is)."""
        self.say(M.MAV_SEVERITY_INFO, BANNER)
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_capabilities(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        self.send(link, self.autopilot_version())
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_reboot(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        if int(p[0]) != 1:
            return int(M.MAV_RESULT_UNSUPPORTED)
        if self.armed:
            return int(M.MAV_RESULT_FAILED)
        self.reboot_pending = True
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_get_home(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        if not self.origin_set:
            return int(M.MAV_RESULT_FAILED)
        self.send(link, self.home_position())
        self.send(link, self.gps_global_origin())
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_mission_current(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        if not 0 <= p[0] < max(1, len(self.mission.items)):
            return int(M.MAV_RESULT_DENIED)
        self.mission.current_seq = int(p[0])
        return int(M.MAV_RESULT_ACCEPTED)

    def _on_set_mode(self, link: int, msg: MAVMessage) -> None:
        """The SET_MODE message: the mode changes as with DO_SET_MODE, but no COMMAND_ACK comes
        back (GCS_Common.cpp ``handle_set_mode``, since February 2024)."""
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.set_mode(msg.custom_mode)

    def _on_request_data_stream(self, link: int, msg: MAVMessage) -> None:
        self.links.setdefault(link, LinkState()).schedule.request_data_stream(
            msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop))

    def _on_param_request_list(self, link: int, msg: MAVMessage) -> None:
        for name in self.params.values:
            self.send(link, self.param_value(name))

    def _on_param_request_read(self, link: int, msg: MAVMessage) -> None:
        names = list(self.params.values)
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self.send(link, self.param_value(names[msg.param_index]))
        elif name in self.params.values:
            self.send(link, self.param_value(name))

    def _on_param_set(self, link: int, msg: MAVMessage) -> None:
        """``GCS_MAVLINK::handle_param_set``: an unknown name or a non-finite value gets no
        reply at all; anything else is stored, in range or not, and the new value goes to every
        channel (``AP_Param::save`` notifies them all)."""
        name = _param_name(msg.param_id)
        if self.params.set(name, float(msg.param_value)):
            self.send(None, self.param_value(name))

    def _on_mission(self, link: int, msg: MAVMessage) -> None:
        for reply in self.mission.handle(link, msg, self._peer(msg), self.t_s):
            self.send(link, reply)
        if self.mission.changed:
            self.params.save({"mission": self.mission.to_json()})
            self.mission.changed = False

    def _on_setpoint(self, link: int, msg: MAVMessage) -> None:
        if self.mode is not RoverMode.GUIDED or not self.origin_set:
            self.counters.setpoints_ignored += 1
            return
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            target, why = guided_target_from_local(msg, self.pose, self.speed_cap_mps())
        else:
            h = self.world.home
            target, why = guided_target_from_global(msg, h.lat_deg, h.lon_deg, self.speed_cap_mps())
        if target is None:
            self.counters.setpoints_ignored += 1
            if why == "acceleration not ignored":
                self.say(M.MAV_SEVERITY_INFO, f"Ignoring {msg.get_type()}; set ACC_IGNORE in mask")
            return
        self.counters.setpoints_accepted += 1
        self.target = target
        self.target_t_us = self.t_us

    def _on_timesync(self, link: int, msg: MAVMessage) -> None:
        if msg.tc1 == 0:
            src_sys, src_comp = self._peer(msg)
            self.send(link, M.MAVLink_timesync_message(int(self.t_s * 1e9), msg.ts1, src_sys, src_comp))

    def _on_file_transfer(self, link: int, msg: MAVMessage) -> None:
        """MAVFTP is not served: NAK every request with FileNotFound so clients fall back at once
        (MAVProxy then fetches parameters with PARAM_REQUEST_LIST)."""
        payload = bytes(msg.payload)
        if len(payload) < 12 or payload[3] == FTP_NAK:
            return
        seq = (int.from_bytes(payload[0:2], "little") + 1) & 0xFFFF
        reply = bytearray(251)
        reply[0:2] = seq.to_bytes(2, "little")
        reply[2] = payload[2]          # session
        reply[3] = FTP_NAK
        reply[4] = 1                   # size of the data: one error code
        reply[5] = payload[3]          # the opcode being answered
        reply[12] = FTP_ERR_FILE_NOT_FOUND
        src_sys, src_comp = self._peer(msg)
        self.send(link, M.MAVLink_file_transfer_protocol_message(0, src_sys, src_comp, list(reply)))

    def _on_set_origin(self, link: int, msg: MAVMessage) -> None:
        pass  # this vehicle has GPS: the EKF sets its own origin, as ArduPilot ignores a late one

    _handlers: ClassVar[dict[str, Callable[[Autopilot, int, MAVMessage], None]]] = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": _on_command,
        "SET_MODE": _on_set_mode,
        "REQUEST_DATA_STREAM": _on_request_data_stream,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "MISSION_COUNT": _on_mission,
        "MISSION_ITEM_INT": _on_mission,
        "MISSION_ITEM": _on_mission,
        "MISSION_REQUEST_LIST": _on_mission,
        "MISSION_REQUEST_INT": _on_mission,
        "MISSION_REQUEST": _on_mission,
        "MISSION_CLEAR_ALL": _on_mission,
        "MISSION_SET_CURRENT": _on_mission,
        "MISSION_ACK": lambda self, link, msg: None,
        "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_setpoint,
        "TIMESYNC": _on_timesync,
        "SET_GPS_GLOBAL_ORIGIN": _on_set_origin,
        "FILE_TRANSFER_PROTOCOL": _on_file_transfer,
        "DISTANCE_SENSOR": _on_proximity_input,
        "OBSTACLE_DISTANCE": _on_proximity_input,
    }
    _commands: ClassVar[dict[int, Callable[[Autopilot, int, MAVMessage, tuple[float, ...]], int]]] = {
        M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_interval,
        M.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_interval,
        M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_capabilities,
        M.MAV_CMD_DO_SEND_BANNER: _cmd_banner,
        M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _cmd_reboot,
        M.MAV_CMD_DO_SET_MISSION_CURRENT: _cmd_mission_current,
        M.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
    }
    # how many leading params each command reads (the rest may legitimately be NaN)
    _command_params: ClassVar[dict[int, int]] = {M.MAV_CMD_DO_SET_MODE: 2, M.MAV_CMD_COMPONENT_ARM_DISARM: 2,
                       M.MAV_CMD_SET_MESSAGE_INTERVAL: 2, M.MAV_CMD_GET_MESSAGE_INTERVAL: 1,
                       M.MAV_CMD_REQUEST_MESSAGE: 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: 1,
                       M.MAV_CMD_DO_SEND_BANNER: 0,
                       M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: 1, M.MAV_CMD_DO_SET_MISSION_CURRENT: 1,
                       M.MAV_CMD_GET_HOME_POSITION: 0}
    reboot_pending = False
    _text_id = 0
    collided_this_step = False

    # --- outgoing ------------------------------------------------------------------------------

    def stream(self, link: int) -> list[MAVMessage]:
        """Messages the link is due now, by its schedule."""
        state = self.links.get(link)
        if state is None:
            return []
        out: list[MAVMessage] = []
        for msg_id in state.schedule.due(self.t_s):
            if not self.ready and msg_id != M.MAVLINK_MSG_ID_HEARTBEAT:
                continue   # only the HEARTBEAT goes out before the main loop runs
            if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR:
                out.extend(self.distance_sensors(state))
            else:
                out.extend(self.build(msg_id) or ())
        return out

    def distance_sensors(self, state: LinkState | None = None) -> list[MAVMessage]:
        """DISTANCE_SENSOR for one channel: rangefinders, or the proximity library's faces."""
        if self.sensor_kind == "rangefinder":
            return _BUILDERS[M.MAVLINK_MSG_ID_DISTANCE_SENSOR](self) or []
        if int(self.params["PRX1_TYPE"]) == 0:
            return []
        ever = state.proximity_ever_valid if state is not None else set()
        return self.proximity.messages(self.t_s, self.time_boot_ms, ever)

    def build(self, msg_id: int) -> list[MAVMessage] | None:
        if msg_id == M.MAVLINK_MSG_ID_DISTANCE_SENSOR:
            return self.distance_sensors()
        builder = _BUILDERS.get(msg_id)
        if builder is not None:
            return builder(self)
        extra = _EXTRA_BUILDERS.get(msg_id)
        return None if extra is None else extra(self)

    def param_value(self, name: str) -> MAVMessage:
        spec = self.params.spec(name)
        assert spec is not None
        names = list(self.params.values)
        return M.MAVLink_param_value_message(name.encode(), self.params[name], param_type(spec),
                                             len(names), names.index(name))

    def home_position(self) -> MAVMessage:
        h = self.world.home
        return M.MAVLink_home_position_message(int(h.lat_deg * 1e7), int(h.lon_deg * 1e7), int(h.alt_m * 1000),
                                               0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0,
                                               time_usec=int(self.t_s * 1e6))

    def gps_global_origin(self) -> MAVMessage:
        h = self.world.home
        return M.MAVLink_gps_global_origin_message(int(h.lat_deg * 1e7), int(h.lon_deg * 1e7),
                                                   int(h.alt_m * 1000), time_usec=int(self.t_s * 1e6))

    def autopilot_version(self) -> MAVMessage:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
        version = (4 << 24) | (7 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_DEV   # 4.7.0-dev, as recorded
        return M.MAVLink_autopilot_version_message(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                   0, 0, 0x52494241, [0] * 18)


def _message_id(value: float) -> bool:
    return 0 <= value <= 0xFFFF and value == int(value)


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


def sensor_kind(config: RoverConfig) -> str:
    """How the layout is reported, as ArduPilot (or a lidar bridge) would.

    * ``proximity``: exactly 8 sectors at 0, 45, ... 315 deg: DISTANCE_SENSOR ids 10-17.
    * ``rangefinder``: up to 10 beams, each at a multiple of 45 deg: DISTANCE_SENSOR id = index.
    * ``lidar``: an evenly spaced ring of at most 72 beams: OBSTACLE_DISTANCE from a lidar
      bridge, plus the 8 proximity sectors the autopilot derives from it.
    """
    beams = config.sensors.beams
    n = len(beams)
    if n == 8 and all(abs(wrap_angle(b.bearing_rad - i * math.pi / 4)) < 1e-6 for i, b in enumerate(beams)):
        return "proximity"
    if n <= 10 and all(bearing_orientation(b.bearing_rad) is not None for b in beams):
        return "rangefinder"
    return "lidar"


def check_sensor_layout(config: RoverConfig) -> None:
    """Refuse a layout that no ArduPilot message could carry."""
    if sensor_kind(config) != "lidar":
        return
    beams = config.sensors.beams
    step = 2 * math.pi / len(beams)
    even = all(abs(wrap_angle(b.bearing_rad - beams[0].bearing_rad - i * step)) < 1e-6 for i, b in enumerate(beams))
    if len(beams) > 72 or not even:
        raise ConfigError(config.sensors.name, "beams",
                          "expected 8 proximity sectors, up to 10 rangefinders at multiples of 45 deg, "
                          "or an evenly spaced ring of at most 72 beams")


_BUILDABLE = set(_BUILDERS) | set(_EXTRA_BUILDERS)
