"""The simulated ArduPilot Rover flight controller, sans-IO.

:class:`Autopilot` holds the vehicle (pose from :mod:`rover_iba.kinematics`, ranges from
:mod:`rover_iba.sensing`), its mode, arming state, parameters, mission and per-link stream
rates. The transport shell (:mod:`sitl.server`) calls :meth:`handle` for every message that
arrives, :meth:`step` to advance simulated time, and :meth:`stream` to collect what a link is
due to receive; everything the autopilot says lands in :attr:`outbox` as (link or None for
all links, message, component id). Nothing here knows about sockets or the wall clock.

Behaviour follows ArduPilot Rover 4.x as recorded in shared/reference/ardupilot-rover-mavlink.md:
boot in INITIALISING, "ArduPilot Ready", "EKF3 IMU0 origin set", "EKF3 IMU0 is using GPS";
GUIDED targets ignored outside GUIDED or without an origin; GUID_TIMEOUT stop with
"target not received last Nsecs, stopping"; every COMMAND_LONG/COMMAND_INT addressed to us
answered with COMMAND_ACK.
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
from sitl.mission import MissionItem, MissionStore
from sitl.params import ParamStore, param_type
from sitl.sensor_faults import SensorFaults
from sitl.streams import StreamSchedule
from sitl.telemetry import BUILDERS as _BUILDERS

M = mavlink
SIMULATED_MODES = {RoverMode.MANUAL, RoverMode.ACRO, RoverMode.HOLD, RoverMode.LOITER, RoverMode.GUIDED}
FTP_NAK = 129
FTP_ERR_FILE_NOT_FOUND = 10
HEADING_GAIN_PER_S = 2.5  # turn rate per radian of heading error (steering controller stand-in)


@dataclass(frozen=True)
class BootTimes:
    """Simulated seconds after power-on (a genuine ArduRover SITL: 2 / 20 / 40 s)."""

    ready_s: float = 2.0
    origin_s: float = 4.0
    gps_s: float = 6.0

    @classmethod
    def like_ardupilot(cls) -> BootTimes:
        return cls(2.0, 20.0, 40.0)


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
    last_gcs_heartbeat_s: float | None = None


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
        self.system_id = int(self.params["SYSID_THISMAV"])
        self.t_s = 0.0
        self.state = VehicleState(Pose2D(w.start.x_m, w.start.y_m, w.start.yaw_rad))
        self.mode = RoverMode.INITIALISING
        self.armed = False
        self.ready = self.origin_set = self.gps_used = False
        self.ekf_failsafe = False
        self.target: GuidedTarget | None = None
        self.target_t_s = 0.0
        self.in_contact = False
        self.failsafe_gcs = False
        self.rng = np.random.default_rng(self.seed)
        self._scan: RangeScan | None = None
        self._scan_t = -1.0
        self._next_lidar_t = 0.0
        self._last_gcs_hb: float | None = None

    def reboot(self) -> None:
        self._reset_vehicle()
        self.say(M.MAV_SEVERITY_INFO, "Rebooting")

    def link_opened(self, link: int) -> None:
        self.links[link] = LinkState()

    def link_closed(self, link: int) -> None:
        self.links.pop(link, None)
        self.mission.forget_link(link)

    # --- helpers -------------------------------------------------------------------------------

    @property
    def time_boot_ms(self) -> int:
        return int(self.t_s * 1000) & 0xFFFFFFFF

    @property
    def pose(self) -> Pose2D:
        return self.state.pose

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
        wp = self.params["WP_SPEED"]
        return wp if wp > 0 else self.params["CRUISE_SPEED"]

    def prearm_failure(self) -> str | None:
        if not self.ready:
            return "PreArm: Waiting for RC"
        if not self.origin_set:
            return "PreArm: AHRS: waiting for home"
        if not self.gps_used:
            return "PreArm: EKF3 not using GPS"
        return None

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
        self.t_s += dt_s
        self._boot_progress()
        self._failsafes()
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
        if self.sensor_kind == "lidar" and self.t_s + 1e-9 >= self._next_lidar_t and self.lidar_rate_hz > 0:
            self._next_lidar_t = self.t_s + 1.0 / self.lidar_rate_hz
            self.lidar_due = True
        else:
            self.lidar_due = False

    def _boot_progress(self) -> None:
        b = self.boot
        if not self.ready and self.t_s >= b.ready_s:
            self.ready = True
            self.mode = RoverMode(int(self.params["INITIAL_MODE"])) if int(
                self.params["INITIAL_MODE"]) in {m.value for m in SIMULATED_MODES} else RoverMode.MANUAL
            if self.mode is RoverMode.GUIDED:
                self.mode = RoverMode.HOLD  # GUIDED needs a position, which is not there yet
            self.say(M.MAV_SEVERITY_INFO, "ArduPilot Ready")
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

    def _failsafes(self) -> None:
        if self.target is not None and self.target.kind is not TargetKind.POSITION:
            timeout = self.params["GUID_TIMEOUT"]
            if self.t_s - self.target_t_s > timeout:
                self.target = None
                self.counters.guided_timeouts += 1
                secs = f"{timeout:.0f}" if abs(timeout - round(timeout)) < 1e-6 else f"{timeout:.1f}"
                self.say(M.MAV_SEVERITY_WARNING, f"target not received last {secs}secs, stopping")
        if (int(self.params["FS_GCS_ENABLE"]) and self.armed and self._last_gcs_hb is not None
                and not self.failsafe_gcs and self.t_s - self._last_gcs_hb > self.params["FS_TIMEOUT"]):
            self.failsafe_gcs = True
            if int(self.params["FS_ACTION"]) != 0:
                self._enter_mode(RoverMode.HOLD)
            self.say(M.MAV_SEVERITY_CRITICAL, "Failsafe: GCS heartbeat lost, HOLD")

    def _control(self) -> tuple[float, float]:
        """(speed, turn rate) demanded of the motors now."""
        if not self.armed or self.ekf_failsafe or self.mode is not RoverMode.GUIDED or self.target is None:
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
            return t.speed_mps * max(0.0, math.cos(err)), rate
        dx, dy = t.north_m - self.pose.x_m, t.east_m - self.pose.y_m
        dist = math.hypot(dx, dy)
        if dist <= max(self.params["WP_RADIUS"], 0.05):
            self.target = None
            self.say(M.MAV_SEVERITY_INFO, "Reached destination")
            return 0.0, 0.0
        err = wrap_angle(math.atan2(dy, dx) - yaw)
        rate = max(-max_rate, min(max_rate, HEADING_GAIN_PER_S * err))
        speed = min(self.speed_cap_mps(), max(0.2, dist)) * max(0.0, math.cos(err))
        return speed, rate

    # --- incoming ------------------------------------------------------------------------------

    def _for_us(self, msg: MAVMessage) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.system_id) and tc in (0, 1)

    def _trusted(self, msg: MAVMessage) -> bool:
        if not int(self.params["SYSID_ENFORCE"]):
            return True
        src = msg.get_srcSystem()
        return src in (int(self.params["SYSID_MYGCS"]), self.system_id)

    def handle(self, link: int, msg: MAVMessage) -> None:
        """One message from a client on a link."""
        self.counters.handled += 1
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        if handler is None:
            return
        if kind != "HEARTBEAT":
            if not self._for_us(msg):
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
        if msg.get_srcSystem() == int(self.params["SYSID_MYGCS"]) and msg.type == M.MAV_TYPE_GCS:
            self._last_gcs_hb = self.t_s
            if self.failsafe_gcs:
                self.failsafe_gcs = False
                self.say(M.MAV_SEVERITY_INFO, "Failsafe: GCS heartbeat back")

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
        if not (0 <= number < 256) or number != int(number):
            return int(M.MAV_RESULT_DENIED)
        try:
            mode = RoverMode(int(number))
        except ValueError:
            return int(M.MAV_RESULT_FAILED)
        if mode not in SIMULATED_MODES or not self.ready:
            if mode not in SIMULATED_MODES:
                self.say(M.MAV_SEVERITY_WARNING, f"Mode change to {mode.name} failed: not simulated")
            return int(M.MAV_RESULT_FAILED)
        if mode in (RoverMode.GUIDED, RoverMode.LOITER) and not self.origin_set:
            self.say(M.MAV_SEVERITY_WARNING, f"Mode change to {mode.name} failed: requires position")
            return int(M.MAV_RESULT_FAILED)
        self._enter_mode(mode)
        return int(M.MAV_RESULT_ACCEPTED)

    def _enter_mode(self, mode: RoverMode) -> None:
        if mode != self.mode:
            self.target = None
        self.mode = mode

    def _cmd_arm(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        if p[0] == 0.0:
            self.armed = False
            self.ekf_failsafe = False
            self.say(M.MAV_SEVERITY_INFO, "Disarming motors")
            return int(M.MAV_RESULT_ACCEPTED)
        if p[0] != 1.0:
            return int(M.MAV_RESULT_UNSUPPORTED)
        if self.armed:
            return int(M.MAV_RESULT_ACCEPTED)
        forced = int(p[1]) == FORCE_ARM_MAGIC
        failure = self.prearm_failure()
        if failure is not None and not forced and int(self.params["ARMING_CHECK"]) != 0:
            self.say(M.MAV_SEVERITY_CRITICAL, failure)
            return int(M.MAV_RESULT_FAILED)
        if not self.ready:
            return int(M.MAV_RESULT_TEMPORARILY_REJECTED)
        self.armed = True
        self.say(M.MAV_SEVERITY_INFO, "Arming motors")
        if not self.gps_used:
            self.ekf_failsafe = True  # a forced arm without a position: the rover will not move
            self.say(M.MAV_SEVERITY_CRITICAL, "EKF failsafe")
        return int(M.MAV_RESULT_ACCEPTED)

    def _cmd_set_interval(self, link: int, msg: MAVMessage, p: tuple[float, ...]) -> int:
        if not _message_id(p[0]):
            return int(M.MAV_RESULT_DENIED)
        ok = self.links.setdefault(link, LinkState()).schedule.set_interval(int(p[0]), p[1])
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
        result = (self.set_mode(msg.custom_mode) if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                  else int(M.MAV_RESULT_DENIED))
        self._ack(link, msg, M.MAVLINK_MSG_ID_SET_MODE, result)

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
        name = _param_name(msg.param_id)
        if self.params.spec(name) is None:
            return  # ArduPilot stays silent about parameters it does not have
        reason = self.params.set(name, float(msg.param_value))
        if reason is not None:
            self.say(M.MAV_SEVERITY_WARNING, f"Param {name} refused: {reason}"[:50])
            self.send(link, self.param_value(name))
        else:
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
        self.target_t_s = self.t_s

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
    }
    _commands: ClassVar[dict[int, Callable[[Autopilot, int, MAVMessage, tuple[float, ...]], int]]] = {
        M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_interval,
        M.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_interval,
        M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_capabilities,
        M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _cmd_reboot,
        M.MAV_CMD_DO_SET_MISSION_CURRENT: _cmd_mission_current,
        M.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
    }
    # how many leading params each command reads (the rest may legitimately be NaN)
    _command_params: ClassVar[dict[int, int]] = {M.MAV_CMD_DO_SET_MODE: 2, M.MAV_CMD_COMPONENT_ARM_DISARM: 2,
                       M.MAV_CMD_SET_MESSAGE_INTERVAL: 2, M.MAV_CMD_GET_MESSAGE_INTERVAL: 1,
                       M.MAV_CMD_REQUEST_MESSAGE: 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: 1,
                       M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: 1, M.MAV_CMD_DO_SET_MISSION_CURRENT: 1,
                       M.MAV_CMD_GET_HOME_POSITION: 0}
    reboot_pending = False
    _text_id = 0
    collided_this_step = False
    lidar_due = False

    # --- outgoing ------------------------------------------------------------------------------

    def stream(self, link: int) -> list[MAVMessage]:
        """Messages the link is due now, by its schedule."""
        state = self.links.get(link)
        if state is None:
            return []
        out: list[MAVMessage] = []
        for msg_id in state.schedule.due(self.t_s):
            out.extend(self.build(msg_id) or ())
        return out

    def build(self, msg_id: int) -> list[MAVMessage] | None:
        builder = _BUILDERS.get(msg_id)
        return None if builder is None else builder(self)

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
        version = (4 << 24) | (5 << 16) | (7 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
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


_BUILDABLE = set(_BUILDERS)
