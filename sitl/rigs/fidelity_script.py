"""The fixed scripted client that records what an ArduPilot Rover does over MAVLink.

The same script runs against ArduPilot's own SITL (``sitl/rigs/record_ardupilot.py`` writes
``tests/fixtures/ardupilot-rover-4.7.json``) and against the bundled SITL
(``tests/test_sitl_fidelity.py``), and the two records are compared. It plays three parties
on two channels (:mod:`sitl.rigs.fidelity_link`):

* channel A: the companion computer (system 1, component 191) that asks for streams, sends
  commands, parameters and GUIDED setpoints, and a lidar bridge (1/158) that feeds the
  autopilot DISTANCE_SENSOR messages for its proximity library (``PRX1_TYPE 2``);
* channel B: a ground station (255/190) that stays on the default streams, and a telemetry
  radio (51/68) that injects RADIO_STATUS.

What it asks and why follows ArduPilot's source (Rover/mode_guided.cpp: the fixed 3 s target
timeout; Rover/GCS_MAVLink_Rover.cpp: setpoint type masks; Rover/mode.cpp: mode checks only
when armed; Rover/AP_Arming_Rover.cpp; libraries/GCS_MAVLink/GCS_Common.cpp, GCS_Param.cpp,
MAVLink_routing.cpp; libraries/AP_Proximity/AP_Proximity_MAV.cpp, AP_Proximity_Boundary_3D.cpp).
Every time in the record is simulated seconds (the autopilot's ``time_boot_ms``).
"""

from __future__ import annotations

import gc
import itertools
import math
from collections import Counter
from typing import Any

from rover_iba.mavlink import dialect as d
from rover_iba.mavlink.dialect import MAVMessage, RoverMode
from rover_iba.mavlink.dialect import mavlink as M
from sitl.rigs.fidelity_link import AUTOPILOT, Arrival, Channel, Periodic, Wire

COMPANION = (1, 191)
LIDAR = (1, 158)
GCS = (255, 190)
RADIO = (51, 68)
A, B = "A", "B"

FEED_HZ = 10.0                     # lidar sweeps per simulated second (ArduPilot drops the sensor after 0.5 s)
FEED_CM = (600, 650, 700, 750, 800, 850, 900, 950)   # per sector, all beyond AVOID_MARGIN (2 m)
FEED_UP_CM = 500
FEED_MIN_CM, FEED_MAX_CM = 20, 1000
STEADY_GAP_S = 0.4                 # a longer pause in the feed (the client was stalled) can time ArduPilot's sensor out
SETPOINT_HZ = 10.0
DRIVE_SPEED_MPS = 0.4              # within the bundled rover's 0.44 m/s
DRIVE_TURN_RADPS = 0.3
AT_REST_MPS = 0.05
STOP_TEXT = "target not received last 3secs, stopping"
REQUESTED_HZ = {                   # what the companion asks for, as rover-iba does (docs/mavlink.md)
    "LOCAL_POSITION_NED": 20.0, "ATTITUDE": 20.0, "DISTANCE_SENSOR": 10.0,
    "EKF_STATUS_REPORT": 2.0, "HEARTBEAT": 5.0,
}
CLOCK_HZ = {"SYSTEM_TIME": 20.0, "EKF_STATUS_REPORT": 5.0, "HEARTBEAT": 5.0}   # channel A, from the start
RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED"}
MODE_NAMES = {m.value: m.name for m in RoverMode}


def _msg_id(name: str) -> int:
    return int(getattr(M, f"MAVLINK_MSG_ID_{name}"))


def _r3(x: float | None) -> float | None:
    return None if x is None else round(x, 3)


class Script:
    """Run once with :meth:`run`; the record is a JSON-ready dict."""

    def __init__(self, wire: Wire) -> None:
        self.w = wire
        self.rec: dict[str, Any] = {}
        self.commands: list[dict[str, Any]] = []
        self.feed_sectors: set[int] = set(range(8))
        self.feed_up = True
        self.statustexts: list[tuple[int, Arrival]] = []   # (index in arrivals, arrival): the autopilot's, on A
        self.ekf_flags = 0
        wire.listeners.append(self._watch)
        self.feed_times: list[float] = []
        self.feed_stopped_s = math.inf
        self.setpoint: MAVMessage | None = None
        self.last_setpoint_s: float | None = None
        self._gcs_beat = Periodic(1.0, self._gcs_heartbeat, enabled=False)
        self._feed = Periodic(1.0 / FEED_HZ, self._feed_sweep, enabled=False)
        self._stream = Periodic(1.0 / SETPOINT_HZ, self._send_setpoint, enabled=False)
        wire.tasks += [Periodic(1.0, self._companion_heartbeat), self._gcs_beat, self._feed, self._stream]

    # --- the parties' periodic messages ----------------------------------------------------------

    def _send(self, channel: str, msg: MAVMessage, identity: tuple[int, int]) -> None:
        self.w.channels[channel].send(msg, identity)

    def _companion_heartbeat(self, now: float) -> None:
        self._send(A, M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                                  0, 0, M.MAV_STATE_ACTIVE, 3), COMPANION)

    def _gcs_heartbeat(self, now: float) -> None:
        self._send(B, M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                  M.MAV_STATE_ACTIVE, 3), GCS)

    def _feed_sweep(self, now: float) -> None:
        """One sweep: every fed sector with the same time_boot_ms (AP_Proximity_MAV groups a
        sweep by its timestamp), then the upward reading."""
        stamp = int(now * 1000)
        msgs = [M.MAVLink_distance_sensor_message(stamp, FEED_MIN_CM, FEED_MAX_CM, FEED_CM[s],
                                                  M.MAV_DISTANCE_SENSOR_LASER, s, s, 0, math.radians(45),
                                                  math.radians(5), [1.0, 0, 0, 0], 100)
                for s in sorted(self.feed_sectors)]
        if self.feed_up:
            msgs.append(M.MAVLink_distance_sensor_message(stamp, FEED_MIN_CM, FEED_MAX_CM, FEED_UP_CM,
                                                          M.MAV_DISTANCE_SENSOR_LASER, 8, d.ORIENTATION_UP, 0,
                                                          math.radians(45), math.radians(5), [1.0, 0, 0, 0], 100))
        if msgs:
            self.w.channels[A].send_many(msgs, LIDAR)
            self.feed_times.append(now)

    def _send_setpoint(self, now: float) -> None:
        if self.setpoint is not None:
            self._send(A, self.setpoint, COMPANION)
            self.last_setpoint_s = now

    # --- helpers ---------------------------------------------------------------------------------

    def _watch(self, a: Arrival) -> None:
        """Keep the few things waited on at hand, so no wait rescans every arrival."""
        if a.channel != A or a.src != AUTOPILOT:
            return
        if a.kind == "STATUSTEXT":
            self.statustexts.append((len(self.w.arrivals) - 1, a))
        elif a.kind == "EKF_STATUS_REPORT":
            self.ekf_flags = int(a.msg.flags)

    def _from_ap(self, kind: str, channel: str = A) -> Any:
        return lambda a: a.channel == channel and a.src == AUTOPILOT and a.kind == kind

    def texts(self, start: int, channel: str = A) -> list[str]:
        return [a.msg.text for a in self.w.since(start) if a.channel == channel and a.src == AUTOPILOT
                and a.kind == "STATUSTEXT"]

    def text_time(self, text: str, start: int = 0) -> float | None:
        """When the autopilot said ``text`` on A (at arrival index ``start`` or later)."""
        return next((a.t_s for i, a in self.statustexts if i >= start and a.msg.text == text), None)

    def command(self, step: str, cmd: int, *params: float, timeout_s: float = 3.0) -> int | None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        start = len(self.w.arrivals)
        t0 = self.w.now_s
        self._send(A, M.MAVLink_command_long_message(1, 1, cmd, 0, *p), COMPANION)
        ack = self.w.wait_for(lambda a: self._from_ap("COMMAND_ACK")(a) and a.msg.command == cmd, timeout_s)
        self.w.wait(0.5)  # texts that follow the ACK (ArduPilot sends PreArm reasons after)
        result = None if ack is None else int(ack.msg.result)
        self.commands.append({
            "step": step, "command": cmd, "params": [round(x, 3) for x in p[:2]], "t_s": _r3(t0),
            "ack_s": None if ack is None else _r3(ack.t_s),
            "result": result, "result_name": None if result is None else RESULT_NAMES.get(result, str(result)),
            "texts": self.texts(start)})
        return result

    def heartbeat(self, label: str, want_mode: int | None = None, armed: bool | None = None,
                  timeout_s: float = 3.0) -> dict[str, Any] | None:
        def ok(a: Arrival) -> bool:
            if not self._from_ap("HEARTBEAT")(a):
                return False
            m = a.msg
            return ((want_mode is None or m.custom_mode == want_mode)
                    and (armed is None or bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed))
        hb = self.w.wait_for(ok, timeout_s)
        out = None if hb is None else _heartbeat_fields(hb)
        self.rec.setdefault("heartbeat", {})[label] = out
        return out

    def rates(self, channel: str, t0: float, t1: float) -> dict[str, float]:
        """Messages per simulated second by type; DISTANCE_SENSOR per sensor id (one message per
        sector and send)."""
        got = [a for a in self.w.arrivals if a.channel == channel and a.src == AUTOPILOT and t0 <= a.t_s < t1]
        counts = Counter(a.kind for a in got)
        ids = {a.msg.id for a in got if a.kind == "DISTANCE_SENSOR"}
        if ids:
            counts["DISTANCE_SENSOR"] = round(counts["DISTANCE_SENSOR"] / len(ids))
        return {k: round(n / (t1 - t0), 2) for k, n in sorted(counts.items())}

    def param_set(self, step: str, name: str, value: float) -> None:
        start = len(self.w.arrivals)
        self._send(A, M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32), COMPANION)
        self.w.wait(2.0)
        self.rec.setdefault("params", {})[step] = self._param_replies(start, name, value)

    def param_read(self, step: str, name: str) -> None:
        start = len(self.w.arrivals)
        self._send(A, M.MAVLink_param_request_read_message(1, 1, name.encode(), -1), COMPANION)
        self.w.wait(2.0)
        self.rec.setdefault("params", {})[step] = self._param_replies(start, name, None)

    def _param_replies(self, start: int, name: str, sent: float | None) -> dict[str, Any]:
        replies = [a for a in self.w.since(start) if a.src == AUTOPILOT and a.kind == "PARAM_VALUE"
                   and a.msg.param_id == name]
        value = replies[0].msg.param_value if replies else None
        return {"name": name, "sent": None if sent is None or not math.isfinite(sent) else sent,
                "sent_repr": None if sent is None else repr(sent),
                "replies_on": sorted({a.channel for a in replies}),
                "value": None if value is None else round(float(value), 4),
                "param_type": replies[0].msg.param_type if replies else None,
                "texts": self.texts(start)}

    # --- the scenario ----------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        w = self.w
        first = w.wait_for(self._from_ap("HEARTBEAT"), 60.0)
        if first is None:
            raise RuntimeError("no HEARTBEAT from the autopilot")
        self.rec["heartbeat"] = {"first": _heartbeat_fields(first)}
        for name, hz in CLOCK_HZ.items():
            self.command(f"clock interval {name}", M.MAV_CMD_SET_MESSAGE_INTERVAL, _msg_id(name), 1e6 / hz)
        self._feed.enabled = True
        self._routing_before_gcs()
        self._modes_before_origin()
        self._arming_before_gps()
        self._wait_gps()
        self._requests()
        self._streams()
        self._data_stream_reset()
        self._params()
        self._guided_stop()
        self._velocity_only()
        self._proximity()
        self._routing_after()
        self.rec["boot"] = self._boot()
        self.rec["commands"] = self.commands
        self.rec["end_s"] = _r3(w.now_s)
        fed = [t for t in self.feed_times if t <= self.feed_stopped_s]
        gaps = [(b - a, a) for a, b in itertools.pairwise(fed)]
        worst = max(gaps, default=(0.0, 0.0))
        self.rec["feed"] = {"sweeps": len(fed), "max_gap_s": _r3(worst[0]), "max_gap_at_s": _r3(worst[1]),
                            "gaps_over_0.4s": sum(1 for g, _ in gaps if g > STEADY_GAP_S),
                            "steady": worst[0] <= STEADY_GAP_S}
        return self.rec

    def _routing_before_gcs(self) -> None:
        """Before anything has been heard on channel B: does a broadcast from A reach it?"""
        w = self.w
        w.run_until(lambda: w.now_s >= 1.0)
        start = len(w.arrivals)
        self._send(A, M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"fidelity: broadcast r1"), COMPANION)
        w.wait(1.5)
        got = [a for a in w.since(start) if a.channel == B and a.src == COMPANION]
        self.rec["routing"] = {"before_b_spoke": {
            "b_got_companion_statustext": any(a.kind == "STATUSTEXT" for a in got),
            "b_got_companion_heartbeat": any(a.kind == "HEARTBEAT" for a in got),
            "b_got_lidar_distance_sensor": any(a.kind == "DISTANCE_SENSOR" and a.src == LIDAR
                                               for a in w.since(start) if a.channel == B)}}
        self._gcs_beat.enabled = True
        self._gcs_beat.next_t_s = w.now_s

    def _modes_before_origin(self) -> None:
        w = self.w
        w.run_until(lambda: self.text_time("ArduPilot Ready") is not None, 30.0)
        w.wait(0.5)
        self.rec["heartbeat"]["after_ready"] = _heartbeat_fields(
            w.wait_for(self._from_ap("HEARTBEAT"), 3.0))
        self.command("mode GUIDED disarmed, no origin", M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED)
        self.heartbeat("GUIDED disarmed", RoverMode.GUIDED)
        self.command("arm in GUIDED, no origin", M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.command("mode HOLD disarmed, no origin", M.MAV_CMD_DO_SET_MODE, 1, RoverMode.HOLD)
        self.heartbeat("HOLD disarmed", RoverMode.HOLD)
        start = len(w.arrivals)
        self._send(A, M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, RoverMode.MANUAL), COMPANION)
        hb = self.heartbeat("MANUAL disarmed", RoverMode.MANUAL)
        w.wait(1.0)
        acks = [a for a in w.since(start) if a.src == AUTOPILOT and a.kind == "COMMAND_ACK"]
        self.rec["set_mode_message"] = {"mode_after": None if hb is None else hb["custom_mode"],
                                        "acks": [{"command": a.msg.command, "result": a.msg.result} for a in acks]}
        self.command("unsupported command (NAV_TAKEOFF)", M.MAV_CMD_NAV_TAKEOFF)
        self.command("unknown command id 45000", 45000)
        if self.command("arm in MANUAL, no origin", M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED:
            self.heartbeat("MANUAL armed", RoverMode.MANUAL, armed=True)
            self.command("disarm", M.MAV_CMD_COMPONENT_ARM_DISARM, 0)

    def _arming_before_gps(self) -> None:
        """After the origin, before GPS: arm in HOLD (ARMING_NEED_LOC 0), then ask for GUIDED armed."""
        w = self.w
        w.run_until(lambda: self.text_time("EKF3 IMU0 origin set") is not None, 80.0)
        w.wait(1.0)
        self.command("mode GUIDED disarmed, before GPS", M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED)
        self.command("arm in GUIDED, before GPS", M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.command("mode HOLD disarmed, before GPS", M.MAV_CMD_DO_SET_MODE, 1, RoverMode.HOLD)
        armed = False
        tries = 0
        while not armed and tries < 5 and self.text_time("EKF3 IMU0 is using GPS") is None:
            tries += 1
            armed = self.command("arm in HOLD, before GPS", M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            if not armed:
                w.wait(2.0)
        self.rec["arm_in_hold_before_gps"] = {"armed": armed, "tries": tries,
                                              "gps_yet": self.text_time("EKF3 IMU0 is using GPS") is not None}
        if armed:
            acked = self.commands[-1]["ack_s"]
            self.heartbeat("HOLD armed", RoverMode.HOLD, armed=True)
            critical = w.wait_for(lambda a: self._from_ap("HEARTBEAT")(a)
                                  and a.msg.system_status == M.MAV_STATE_CRITICAL, 5.0)
            self.rec["arm_in_hold_before_gps"]["critical_after_s"] = (
                None if critical is None or acked is None else _r3(critical.t_s - acked))
            self.command("mode GUIDED armed, before GPS", M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED)
            self.heartbeat("after GUIDED refused", armed=True)
            self.command("disarm", M.MAV_CMD_COMPONENT_ARM_DISARM, 0)

    def _wait_gps(self) -> None:
        w = self.w
        w.run_until(lambda: self.text_time("EKF3 IMU0 is using GPS") is not None, 120.0)
        w.run_until(lambda: bool(self.ekf_flags & d.EKF_POS_HORIZ_ABS), w.now_s + 10.0)
        w.wait(1.0)

    def _requests(self) -> None:
        w = self.w
        got: dict[str, bool] = {}
        for name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION", "AUTOPILOT_VERSION"):
            start = len(w.arrivals)
            self.command(f"request {name}", M.MAV_CMD_REQUEST_MESSAGE, _msg_id(name))
            got[name] = any(a.kind == name and a.src == AUTOPILOT and a.channel == A for a in w.since(start))
            if name == "AUTOPILOT_VERSION":
                ver = next((a.msg for a in w.since(start) if a.kind == name and a.src == AUTOPILOT), None)
                if ver is not None:
                    v = int(ver.flight_sw_version)
                    custom = bytes(int(x) & 0xFF for x in ver.flight_custom_version)
                    self.rec["autopilot_version"] = {
                        "flight_sw_version": f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}",
                        "flight_custom_version": custom.split(b"\0", 1)[0].decode("ascii", "replace"),
                        "type": v & 0xFF, "capabilities": int(ver.capabilities),
                        "mavlink2": bool(ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)}
        self.rec["requested_messages_arrived"] = got
        self.command("send banner", M.MAV_CMD_DO_SEND_BANNER)

    def _streams(self) -> None:
        """Default rates on B (nothing asked there), asked-for rates on A, over the same window."""
        w = self.w
        for name, hz in REQUESTED_HZ.items():
            self.command(f"interval {name} {hz:g} Hz", M.MAV_CMD_SET_MESSAGE_INTERVAL, _msg_id(name), 1e6 / hz)
        self.command("interval OBSTACLE_DISTANCE 20 Hz", M.MAV_CMD_SET_MESSAGE_INTERVAL,
                     _msg_id("OBSTACLE_DISTANCE"), 50_000)
        w.wait(1.0)
        t0 = w.now_s
        w.wait(10.0)
        t1 = w.now_s
        unsolicited = sorted({a.msg.param_id for a in w.arrivals if a.channel == B and a.src == AUTOPILOT
                              and a.kind == "PARAM_VALUE" and t0 <= a.t_s < t1})
        self.rec["streams"] = {
            "window_s": [_r3(t0), _r3(t1)],
            "unsolicited_param_values": unsolicited,
            "default_on_B": self.rates(B, t0, t1),
            "requested_on_A": self.rates(A, t0, t1),
            "asked": CLOCK_HZ | REQUESTED_HZ,
        }

    def _data_stream_reset(self) -> None:
        """A ground station's REQUEST_DATA_STREAM on the companion's channel (as through a shared
        mavlink-router port) sets the whole POSITION group, the interval asked for included."""
        w = self.w
        self._send(A, M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 2, 1), GCS)
        w.wait(0.5)
        t0 = w.now_s
        w.wait(4.0)
        after = self.rates(A, t0, w.now_s).get("LOCAL_POSITION_NED", 0.0)
        self.command("interval LOCAL_POSITION_NED 20 Hz again", M.MAV_CMD_SET_MESSAGE_INTERVAL,
                     _msg_id("LOCAL_POSITION_NED"), 50_000)
        w.wait(0.5)
        t1 = w.now_s
        w.wait(2.0)
        self.rec["request_data_stream_on_A"] = {
            "sent": {"stream": "POSITION", "rate_hz": 2, "from": list(GCS)},
            "local_position_hz_after": after,
            "local_position_hz_after_interval_again": self.rates(A, t1, w.now_s).get("LOCAL_POSITION_NED", 0.0)}

    def _params(self) -> None:
        self.param_read("read WP_SPEED", "WP_SPEED")
        self.param_read("read MAV_SYSID", "MAV_SYSID")
        self.param_read("read SYSID_THISMAV (renamed in 4.7)", "SYSID_THISMAV")
        self.param_read("read GUID_TIMEOUT (not a Rover parameter)", "GUID_TIMEOUT")
        self.param_set("set WP_RADIUS 2.5", "WP_RADIUS", 2.5)
        self.param_set("set GUID_TIMEOUT 1 (unknown)", "GUID_TIMEOUT", 1.0)
        self.param_set("set WP_RADIUS NaN", "WP_RADIUS", math.nan)
        self.param_set("set WP_RADIUS inf", "WP_RADIUS", math.inf)
        self.param_set("set FS_TIMEOUT 0.5 (range 1..100)", "FS_TIMEOUT", 0.5)
        self.param_set("set FS_TIMEOUT 1.5 (back)", "FS_TIMEOUT", 1.5)

    def _speeds(self, t0: float, t1: float) -> list[tuple[float, float, float, float]]:
        """(t, speed, vx, vy) from LOCAL_POSITION_NED on A in [t0, t1)."""
        return [(a.t_s, math.hypot(a.msg.vx, a.msg.vy), a.msg.vx, a.msg.vy) for a in self.w.arrivals
                if self._from_ap("LOCAL_POSITION_NED")(a) and t0 <= a.t_s < t1]

    def _yaw_now(self) -> float:
        att = next((a for a in reversed(self.w.arrivals) if self._from_ap("ATTITUDE")(a)), None)
        return 0.0 if att is None else float(att.msg.yaw)

    def _stream_setpoints(self, msg: MAVMessage, seconds: float) -> tuple[float, float]:
        w = self.w
        self.setpoint = msg
        self._stream.enabled = True
        self._stream.next_t_s = w.now_s
        t_start = w.now_s
        w.wait(seconds)
        self._stream.enabled = False
        self.setpoint = None
        assert self.last_setpoint_s is not None
        return t_start, self.last_setpoint_s

    def _after_stop(self, label: str, t_last: float, start: int, watch_s: float = 6.0) -> dict[str, Any]:
        w = self.w
        w.run_until(lambda: w.now_s >= t_last + watch_s)
        t_text = self.text_time(STOP_TEXT, start)
        samples = self._speeds(t_last - 1.0, t_last + watch_s)
        moving = [t for t, v, _, _ in samples if v >= AT_REST_MPS]
        rest = None
        if samples and samples[-1][1] < AT_REST_MPS:
            rest = next((t for t, v, _, _ in samples if t > (moving[-1] if moving else t_last - 1.0)), None)
        trace = []
        for k in range(-4, int(watch_s * 4) + 1):
            t = t_last + k / 4
            near = min(samples, key=lambda s: abs(s[0] - t), default=None)
            if near is not None and abs(near[0] - t) < 0.15:
                trace.append([round(k / 4, 2), round(near[1], 3)])
        return {"label": label, "last_setpoint_s": _r3(t_last),
                "stop_text_after_s": None if t_text is None else _r3(t_text - t_last),
                "at_rest_after_s": None if rest is None else _r3(rest - t_last),
                "speed_trace": trace}

    def _guided_stop(self) -> None:
        w = self.w
        self.command("mode GUIDED disarmed, EKF ready", M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED)
        self.heartbeat("GUIDED disarmed, EKF ready", RoverMode.GUIDED)
        self.command("arm in GUIDED, EKF ready", M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.heartbeat("GUIDED armed", RoverMode.GUIDED, armed=True)
        w.wait(1.0)
        start = len(w.arrivals)
        yaw0 = self._yaw_now()
        msg = M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_BODY_NED, d.TYPE_MASK_VELOCITY_YAW_RATE, 0, 0, 0, DRIVE_SPEED_MPS, 0, 0, 0, 0, 0,
            0, DRIVE_TURN_RADPS)
        t_start, t_last = self._stream_setpoints(msg, 6.0)
        drive = self._speeds(t_last - 2.0, t_last + 0.01)
        rates = [float(a.msg.yawspeed) for a in w.arrivals if self._from_ap("ATTITUDE")(a)
                 and t_last - 2.0 <= a.t_s <= t_last]
        out = self._after_stop("speed + turn rate (1479, BODY_NED)", t_last, start)
        out.update({
            "sent": {"vx_mps": DRIVE_SPEED_MPS, "yaw_rate_radps": DRIVE_TURN_RADPS, "rate_hz": SETPOINT_HZ,
                     "seconds": _r3(t_last - t_start)},
            "measured_speed_mps": _r3(sum(v for _, v, _, _ in drive) / len(drive)) if drive else None,
            "measured_yaw_rate_radps": _r3(sum(rates) / len(rates)) if rates else None,
            "yaw_turned_rad": _r3(_wrap(self._yaw_now() - yaw0)),
        })
        self.rec["guided_stop"] = out

    def _velocity_only(self) -> None:
        """Velocity-only (3527) toward the rover's back: Rover turns round and drives forward."""
        w = self.w
        start = len(w.arrivals)
        heading = _wrap(self._yaw_now() + math.pi)
        vx, vy = DRIVE_SPEED_MPS * math.cos(heading), DRIVE_SPEED_MPS * math.sin(heading)
        msg = M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, d.TYPE_MASK_VELOCITY, 0, 0, 0, vx, vy, 0, 0, 0, 0, 0, 0)
        pos0 = self._position()
        t_start, t_last = self._stream_setpoints(msg, 10.0)
        pos1 = self._position()
        samples = self._speeds(t_start, t_last + 0.01)
        yaws = [(a.t_s, float(a.msg.yaw)) for a in w.arrivals if self._from_ap("ATTITUDE")(a)
                and t_start <= a.t_s <= t_last]
        forward = []
        for t, _, svx, svy in samples:
            yaw = min(yaws, key=lambda y: abs(y[0] - t))[1] if yaws else 0.0
            forward.append(svx * math.cos(yaw) + svy * math.sin(yaw))
        late = forward[len(forward) * 2 // 3:]
        within = next((t for t, y in yaws if abs(_wrap(y - heading)) < math.radians(10)), None)
        out = self._after_stop("velocity only (3527, LOCAL_NED), toward the tail", t_last, start)
        dx, dy = pos1[0] - pos0[0], pos1[1] - pos0[1]
        out.update({
            "sent": {"vx_mps": _r3(vx), "vy_mps": _r3(vy), "course_rad": _r3(heading), "rate_hz": SETPOINT_HZ,
                     "seconds": _r3(t_last - t_start)},
            "heading_within_10deg_after_s": None if within is None else _r3(within - t_start),
            "final_heading_error_rad": _r3(_wrap(self._yaw_now() - heading)),
            "track_error_rad": _r3(_wrap(math.atan2(dy, dx) - heading)) if math.hypot(dx, dy) > 0.5 else None,
            "distance_m": _r3(math.hypot(dx, dy)),
            "min_forward_speed_mps": _r3(min(forward)) if forward else None,
            "late_forward_speed_mps": _r3(sum(late) / len(late)) if late else None,
        })
        self.rec["velocity_only"] = out
        self.command("disarm after driving", M.MAV_CMD_COMPONENT_ARM_DISARM, 0)

    def _position(self) -> tuple[float, float]:
        lp = next((a for a in reversed(self.w.arrivals) if self._from_ap("LOCAL_POSITION_NED")(a)), None)
        return (0.0, 0.0) if lp is None else (float(lp.msg.x), float(lp.msg.y))

    def _sectors(self, t0: float, t1: float) -> dict[int, list[Arrival]]:
        out: dict[int, list[Arrival]] = {}
        for a in self.w.arrivals:
            if self._from_ap("DISTANCE_SENSOR")(a) and t0 <= a.t_s < t1:
                out.setdefault(int(a.msg.id), []).append(a)
        return out

    def _proximity(self) -> None:
        """What ArduPilot re-streams from the fed sectors, and when one or all of them stop."""
        w = self.w
        t0 = w.now_s
        w.wait(2.0)
        fed = self._sectors(t0, w.now_s)
        latest = {str(i): _distance_fields(v[-1].msg) for i, v in sorted(fed.items())}
        rate = {str(i): round(len(v) / (w.now_s - t0), 2) for i, v in sorted(fed.items())}
        # one sector stops (orientation 2, sent by ArduPilot as id 12); the rest keep coming
        self.feed_sectors.discard(2)
        t_stop = w.now_s
        w.wait(4.0)
        after = self._sectors(t_stop, w.now_s)
        s12 = after.get(12, [])
        went_max = next((a for a in s12 if a.msg.current_distance >= a.msg.max_distance), None)
        others = {i: sorted({a.msg.current_distance for a in after.get(i, [])}) for i in range(10, 18) if i != 12}
        one = {"stopped_orientation": 2, "id": 12,
               "max_after_s": None if went_max is None else _r3(went_max.t_s - t_stop),
               "value_then": None if went_max is None else int(went_max.msg.current_distance),
               "still_streamed_hz": round(len(s12) / (w.now_s - t_stop), 2),
               "others_unchanged": all(v == [FEED_CM[i - 10]] for i, v in others.items())}
        # everything stops, the upward reading too
        self.feed_stopped_s = w.now_s
        self.feed_sectors.clear()
        self.feed_up = False
        start = len(w.arrivals)
        t_all = w.now_s
        w.wait(4.0)
        rest = self._sectors(t_all, w.now_s)
        last = max((a.t_s for v in rest.values() for a in v), default=None)
        all_stop = {"last_distance_sensor_after_s": None if last is None else _r3(last - t_all),
                    "still_streaming_at_end": last is not None and last > w.now_s - 0.5,
                    "ids_seen_after_stop": sorted(rest),
                    "any_sent_at_max": any(a.msg.current_distance >= a.msg.max_distance
                                           for i, v in rest.items() if i != 12 for a in v),
                    "texts": self.texts(start)}
        self.rec["proximity"] = {"fed": {"sectors_cm": list(FEED_CM), "up_cm": FEED_UP_CM, "min_cm": FEED_MIN_CM,
                                         "max_cm": FEED_MAX_CM, "rate_hz": FEED_HZ, "from": list(LIDAR)},
                                 "restream": latest, "restream_rate_hz": rate,
                                 "one_sector_stopped": one, "all_stopped": all_stop}
        self.feed_sectors = set(range(8))
        self.feed_up = True

    def _routing_after(self) -> None:
        """With routes learned on both channels (the GCS on B, the companion on A)."""
        w = self.w
        start = len(w.arrivals)
        self._send(A, M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"fidelity: broadcast r2"), COMPANION)
        self._send(B, M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"fidelity: broadcast r3"), GCS)
        self._send(B, M.MAVLink_radio_status_message(200, 180, 90, 40, 35, 0, 0), RADIO)
        self._send(A, M.MAVLink_command_long_message(255, 190, 31000, 0, 0, 0, 0, 0, 0, 0, 0), COMPANION)
        self._send(A, M.MAVLink_command_long_message(7, 1, 31001, 0, 0, 0, 0, 0, 0, 0, 0), COMPANION)
        w.wait(2.0)
        new = w.since(start)
        seen_all = w.arrivals

        def got(channel: str, src: tuple[int, int], kind: str, arrivals: list[Arrival]) -> bool:
            return any(a.channel == channel and a.src == src and a.kind == kind for a in arrivals)
        routing = self.rec["routing"]
        routing["after_both_spoke"] = {
            "b_got_companion_statustext": got(B, COMPANION, "STATUSTEXT", new),
            "a_got_gcs_statustext": got(A, GCS, "STATUSTEXT", new),
            "a_got_radio_status": got(A, RADIO, "RADIO_STATUS", new),
            "b_got_command_for_gcs": any(a.channel == B and a.kind == "COMMAND_LONG" and a.msg.command == 31000
                                         for a in new),
            "b_got_command_for_unknown_system": any(a.channel == B and a.kind == "COMMAND_LONG"
                                                    and a.msg.command == 31001 for a in new),
            "ack_for_unknown_system": any(a.kind == "COMMAND_ACK" and a.msg.command == 31001 for a in new),
        }
        routing["whole_run"] = {
            "b_got_companion_heartbeat": got(B, COMPANION, "HEARTBEAT", seen_all),
            "a_got_gcs_heartbeat": got(A, GCS, "HEARTBEAT", seen_all),
            "b_got_lidar_distance_sensor": got(B, LIDAR, "DISTANCE_SENSOR", seen_all),
            "b_got_companion_setpoints": got(B, COMPANION, "SET_POSITION_TARGET_LOCAL_NED", seen_all),
            "b_got_companion_commands": got(B, COMPANION, "COMMAND_LONG", seen_all),
        }

    def _boot(self) -> dict[str, Any]:
        w = self.w
        texts = [{"t_s": _r3(a.t_s), "severity": int(a.msg.severity), "text": a.msg.text}
                 | ({"before_first_timestamp": True} if a.before_clock else {})
                 for a in w.arrivals if a.channel == A and a.src == AUTOPILOT and a.kind == "STATUSTEXT"
                 and not a.msg.text.startswith("fidelity:")]
        first_mode = next((a for a in w.arrivals if self._from_ap("HEARTBEAT")(a)
                           and a.msg.custom_mode != RoverMode.INITIALISING), None)
        ekf = [(a.t_s, int(a.msg.flags)) for a in w.arrivals if self._from_ap("EKF_STATUS_REPORT")(a)]
        first_lp = next((a for a in w.arrivals if self._from_ap("LOCAL_POSITION_NED")(a)), None)
        first_gp = next((a for a in w.arrivals if self._from_ap("GLOBAL_POSITION_INT")(a)), None)
        first_local = None if first_lp is None else first_lp.t_s
        fixes: list[list[Any]] = []
        for a in w.arrivals:
            if self._from_ap("GPS_RAW_INT")(a) and (not fixes or fixes[-1][1] != a.msg.fix_type):
                fixes.append([_r3(a.t_s), int(a.msg.fix_type)])
        changes: list[list[Any]] = []
        for t, flags in ekf:
            if not changes or changes[-1][1] != flags:
                changes.append([_r3(t), flags])
        ready = next((a for a in w.arrivals if a.channel == A and a.src == AUTOPILOT and a.kind == "STATUSTEXT"
                      and a.msg.text == "ArduPilot Ready"), None)
        stamped = next((a for a in w.arrivals if a.src == AUTOPILOT and not a.before_clock), None)
        return {
            "ready_s": None if ready is None else _r3(ready.t_s),
            "ready_before_first_timestamp": None if ready is None else ready.before_clock,
            "first_timestamp_s": None if stamped is None else _r3(stamped.t_s),
            "first_timestamped_message": None if stamped is None else stamped.kind,
            "origin_s": self.text_time("EKF3 IMU0 origin set"),
            "using_gps_s": self.text_time("EKF3 IMU0 is using GPS"),
            "first_mode_s": None if first_mode is None else _r3(first_mode.t_s),
            "first_mode": None if first_mode is None else MODE_NAMES.get(first_mode.msg.custom_mode),
            "ekf_pos_horiz_abs_s": next((_r3(t) for t, f in ekf if f & d.EKF_POS_HORIZ_ABS), None),
            "first_local_position_s": _r3(first_local),
            "first_local_position_m": None if first_lp is None else [round(first_lp.msg.x, 2),
                                                                      round(first_lp.msg.y, 2)],
            "gps_fix_changes": fixes[:10],
            "first_global_position": None if first_gp is None else {
                "t_s": _r3(first_gp.t_s), "lat": first_gp.msg.lat, "lon": first_gp.msg.lon, "alt": first_gp.msg.alt,
                "relative_alt": first_gp.msg.relative_alt, "hdg": first_gp.msg.hdg},
            "ekf_flag_changes": changes[:20],
            "statustexts": texts,
        }


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _heartbeat_fields(a: Arrival | None) -> dict[str, Any] | None:
    if a is None:
        return None
    m = a.msg
    return {"t_s": _r3(a.t_s), "type": m.type, "autopilot": m.autopilot, "base_mode": m.base_mode,
            "custom_mode": m.custom_mode, "mode": MODE_NAMES.get(m.custom_mode), "system_status": m.system_status,
            "armed": bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED), "mavlink_version": m.mavlink_version}


def _distance_fields(m: MAVMessage) -> dict[str, Any]:
    return {"orientation": m.orientation, "min_distance": m.min_distance, "max_distance": m.max_distance,
            "current_distance": m.current_distance, "type": m.type, "covariance": m.covariance,
            "horizontal_fov": round(float(m.horizontal_fov), 4), "vertical_fov": round(float(m.vertical_fov), 4),
            "signal_quality": m.signal_quality}


def run_script(wire: Wire) -> dict[str, Any]:
    """The whole script against whatever autopilot sends to ``wire``'s two channels.

    The cyclic garbage collector is off meanwhile: with every message of the run kept, a full
    collection took long enough (hundreds of ms of wall time) to stall the 10 Hz lidar feed past
    ArduPilot's 0.5 s proximity timeout."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        return Script(wire).run()
    finally:
        if enabled:
            gc.enable()


def open_wire(wall_limit_s: float = 20.0) -> tuple[Wire, int, int]:
    """A wire on two UDP ports of 127.0.0.1, and the ports (channel A's, channel B's)."""
    a, b = Channel(A), Channel(B)
    return Wire({A: a, B: b}, wall_limit_s=wall_limit_s), a.port, b.port
