"""How an ArduPilot Rover with car steering turns a GUIDED speed + turn-rate target into motion.

A fixed script, run against ArduPilot's own SITL with its default car model (``--model rover``:
Ackermann steering, ``libraries/SITL/SIM_Rover.cpp``: 1.8 m minimum turning circle, 35 degree
wheel lock) by ``python -m sitl.rigs.record_car_steering`` (the record is
``tests/fixtures/ardupilot-rover-car-steering.json``), and against the bundled SITL's car in this
process (``tests/test_car_fidelity.py``), so that the two can be compared.

After the usual boot (EKF on GPS, GUIDED, armed) it streams SET_POSITION_TARGET_LOCAL_NED at
10 Hz for a few simulated seconds per segment and records, over each segment's last seconds,
the forward speed (LOCAL_POSITION_NED projected on the heading: negative is reversing) and the
turn rate (ATTITUDE.yawspeed):

* speed + turn rate (type_mask 1479, MAV_FRAME_BODY_NED): at rest with a turn rate, within the
  steering's reach, beyond it (the wheel lock limits it to speed / turning radius), both ways,
  at a higher speed, and with a negative speed (reverse);
* speed + heading (type_mask 2503): the turn rate it reaches toward a heading 90 degrees off.

What ArduPilot does with them is ``Rover/mode_guided.cpp`` (set_desired_turn_rate_and_speed),
``Rover/mode.cpp`` (calc_steering_from_turn_rate), ``libraries/APM_Control/AR_AttitudeControl.cpp``
(get_steering_out_rate: ATC_STR_RAT_MAX, and a lateral-acceleration limit ATC_TURN_MAX_G that
assumes at least 1 m/s), ``libraries/AR_Motors/AP_MotorsUGV.cpp`` (steering reversed when
backing up) and the vehicle model itself (SIM_Rover.cpp: no yaw without speed).
"""

from __future__ import annotations

import gc
import math
from typing import Any

from rover_iba.mavlink import dialect as d
from rover_iba.mavlink.dialect import MAVMessage, RoverMode
from rover_iba.mavlink.dialect import mavlink as M
from sitl.rigs.fidelity_link import Wire
from sitl.rigs.fidelity_script import Script, _msg_id, _r3

SEGMENT_S = 8.0        # each command streamed this long (simulated seconds) ...
MEASURE_S = 2.5        # ... and measured over its last this long (steady state)
REST_S = 3.0           # zero speed between segments
# (label, speed m/s, turn rate rad/s); positive turn rate is clockwise seen from above
TURN_RATE_SEGMENTS: tuple[tuple[str, float, float], ...] = (
    ("at rest, turn 0.5", 0.0, 0.5),
    ("0.44 m/s, turn 0.2", 0.44, 0.2),
    ("0.44 m/s, turn 0.4", 0.44, 0.4),
    ("0.44 m/s, turn 1.0", 0.44, 1.0),
    ("0.44 m/s, turn -1.0", 0.44, -1.0),
    ("0.2 m/s, turn 1.0", 0.2, 1.0),
    ("1.0 m/s, turn 0.5", 1.0, 0.5),
    ("1.0 m/s, turn 2.0", 1.0, 2.0),
    ("-0.3 m/s, turn 0.2", -0.3, 0.2),
    ("-0.3 m/s, turn -1.0", -0.3, -1.0),
)
HEADING_OFFSET_RAD = math.radians(90.0)
HEADING_SPEED_MPS = 0.44


class CarSteeringScript(Script):
    """The boot and helpers of the fidelity script; the scenario is the segments above."""

    def run(self) -> dict[str, Any]:
        w = self.w
        first = w.wait_for(self._from_ap("HEARTBEAT"), 60.0)
        if first is None:
            raise RuntimeError("no HEARTBEAT from the autopilot")
        for name, hz in (("SYSTEM_TIME", 20.0), ("EKF_STATUS_REPORT", 5.0), ("HEARTBEAT", 5.0),
                         ("LOCAL_POSITION_NED", 20.0), ("ATTITUDE", 20.0)):
            self.command(f"interval {name}", M.MAV_CMD_SET_MESSAGE_INTERVAL, _msg_id(name), 1e6 / hz)
        self._feed.enabled = True
        self._wait_gps()
        self.command("mode GUIDED", M.MAV_CMD_DO_SET_MODE, 1, RoverMode.GUIDED)
        self.command("arm", M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        armed = self.heartbeat("GUIDED armed", RoverMode.GUIDED, armed=True)
        if armed is None:
            raise RuntimeError(f"not armed in GUIDED: {self.commands[-1]['texts']}")
        w.wait(1.0)
        segments = []
        for label, v, r in TURN_RATE_SEGMENTS:
            segments.append(self._segment(label, self._turn_rate(v, r), v, r))
            self._segment("rest", self._turn_rate(0.0, 0.0), 0.0, 0.0, seconds=REST_S)
        self.rec["turn_rate"] = segments
        yaw = self._yaw_now()
        target = yaw + HEADING_OFFSET_RAD
        msg = M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, d.TYPE_MASK_VELOCITY_YAW, 0, 0, 0, HEADING_SPEED_MPS, 0, 0, 0, 0, 0,
            target, 0)
        t0 = w.now_s
        self._stream_setpoints(msg, SEGMENT_S)
        rates = [(a.t_s, float(a.msg.yawspeed), float(a.msg.yaw)) for a in w.arrivals
                 if self._from_ap("ATTITUDE")(a) and a.t_s >= t0]
        reached = next((t - t0 for t, _, y in rates if abs(_wrap(y - target)) < math.radians(5.0)), None)
        self.rec["heading"] = {
            "sent": {"speed_mps": HEADING_SPEED_MPS, "heading_offset_deg": 90.0, "type_mask": 2503},
            "peak_yaw_rate_radps": _r3(max((abs(x) for _, x, _ in rates), default=0.0)),
            "reached_within_5deg_after_s": _r3(reached),
        }
        self._segment("rest", self._turn_rate(0.0, 0.0), 0.0, 0.0, seconds=REST_S)
        self.rec["end_s"] = _r3(w.now_s)
        return self.rec

    @staticmethod
    def _turn_rate(speed_mps: float, rate_radps: float) -> MAVMessage:
        return M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_BODY_NED, d.TYPE_MASK_VELOCITY_YAW_RATE, 0, 0, 0, speed_mps, 0, 0, 0, 0, 0,
            0, rate_radps)

    def _segment(self, label: str, msg: MAVMessage, v: float, r: float,
                 seconds: float = SEGMENT_S) -> dict[str, Any]:
        w = self.w
        t_start, t_last = self._stream_setpoints(msg, seconds)
        t0 = t_last - MEASURE_S
        att = [a for a in w.arrivals if self._from_ap("ATTITUDE")(a) and t0 <= a.t_s <= t_last]
        pos = [a for a in w.arrivals if self._from_ap("LOCAL_POSITION_NED")(a) and t0 <= a.t_s <= t_last]
        yaw_of = (lambda t: min(att, key=lambda a: abs(a.t_s - t)).msg.yaw) if att else (lambda t: 0.0)
        fwd = [a.msg.vx * math.cos(yaw_of(a.t_s)) + a.msg.vy * math.sin(yaw_of(a.t_s)) for a in pos]
        rates = [float(a.msg.yawspeed) for a in att]
        speed = sum(fwd) / len(fwd) if fwd else None
        rate = sum(rates) / len(rates) if rates else None
        radius = None if speed is None or rate is None or abs(rate) < 1e-3 else abs(speed / rate)
        every = [a for a in w.arrivals if self._from_ap("ATTITUDE")(a) and t_start <= a.t_s <= t_last]
        trace = []
        for k in range(int(seconds * 2) + 1):
            near = min(every, key=lambda a: abs(a.t_s - t_start - k / 2), default=None)
            if near is not None and abs(near.t_s - t_start - k / 2) < 0.15:
                trace.append([k / 2, _r3(float(near.msg.yawspeed))])
        return {"label": label, "sent": {"speed_mps": v, "yaw_rate_radps": r},
                "speed_mps": _r3(speed), "yaw_rate_radps": _r3(rate), "turn_radius_m": _r3(radius),
                "yaw_rate_trace": trace}


def _wrap(a: float) -> float:
    return math.remainder(a, math.tau)


def run_car_script(wire: Wire) -> dict[str, Any]:
    """The script against whatever autopilot sends to ``wire`` (see run_script: gc off meanwhile)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        return CarSteeringScript(wire).run()
    finally:
        if enabled:
            gc.enable()


__all__ = ["TURN_RATE_SEGMENTS", "CarSteeringScript", "run_car_script"]
