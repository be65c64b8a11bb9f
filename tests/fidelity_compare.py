"""Compare two records of sitl/rigs/fidelity_script.py: what differs, beyond stated tolerances.

The tolerances, and why each is what it is (every figure from the genuine ArduRover 4.7 SITL on
this machine, six recordings at speedup 10 and 4):

* ``T_EVENT_S`` 0.3 s: an event seen through a 5-20 Hz stream or a STATUSTEXT (boot texts, EKF
  flags); the genuine runs agreed within 0.05 s.
* ``T_1HZ_S`` 1.05 s: an event only a 1 Hz default stream shows (the GPS fix, the first
  LOCAL_POSITION_NED): the stream's phase alone moves it by up to a second.
* ``T_STOP_S`` 0.15 s: the GUIDED stop text after the last setpoint, fixed at 3 s in
  Rover/mode_guided.cpp; measured 3.00-3.06 s (the client's clock moves in 0.05 s steps).
* ``T_BRAKE_S`` 0.4 s: the rover at rest after the last setpoint: 3 s plus braking, which is
  the vehicle's own (the genuine rover-skid model takes ~0.7 s from 0.4 m/s, 3.66-3.74 s in all;
  the bundled rover's 1 m/s^2 limit ~0.4 s).
* ``T_TURN_S`` 0.6 s: turning round to a velocity-only course (2.20-2.74 s measured): the steering
  controller is the vehicle's own.
* ``PRX_WINDOW_S`` 1.0-2.0 s: a proximity face is dropped once more than 1 s old, checked every
  0.75 s on a timer of its own; its last sweep is applied when the next one (0.1 s later) begins
  (AP_Proximity_Boundary_3D.cpp, AP_Proximity_MAV.cpp), and the sector is re-streamed at 10 Hz:
  anywhere from 1.0 to 1.95 s after the client stops feeding it, by the timer's phase. Measured
  1.30-1.90 s in steady runs, so each record is held to the window, not to the other.
* ``RATE_FRAC`` 15 %: message rates over a 10 s window (the genuine hit every asked rate within 1 %).
"""

from __future__ import annotations

import math
from typing import Any

T_EVENT_S = 0.3
T_1HZ_S = 1.05
T_STOP_S = 0.15
T_BRAKE_S = 0.4
T_TURN_S = 0.6
PRX_WINDOW_S = (1.0, 2.0)
T_PRX_GONE_S = 0.2   # sectors stop 0.5 s after the last reading (PROXIMITY_MAV_TIMEOUT_MS), less the sweep period
RATE_FRAC = 0.15
SPEED_FRAC = 0.05
KEY_TEXTS = ("ArduPilot Ready", "EKF3 IMU0 origin set", "EKF3 IMU0 is using GPS", "AHRS: EKF3 active")
# PARAM_VALUE comes unasked when ArduPilot saves a calibration (BARO1_GND_PRESS, BARO2_GND_PRESS
# in the recording), TIMESYNC and the rest are streams; only streams are compared
NOT_STREAMS = frozenset({"PARAM_VALUE", "STATUSTEXT", "COMMAND_ACK", "HOME_POSITION", "GPS_GLOBAL_ORIGIN",
                         "AUTOPILOT_VERSION", "MISSION_ITEM_REACHED"})
EXACT_TEXT_STEPS = ("mode GUIDED armed, before GPS", "disarm", "interval OBSTACLE_DISTANCE 20 Hz")
# WP_SPEED: the recording's defaults files (rover-skid.parm) set 3; ArduPilot's default, the bundled one, is 2
VALUE_MAY_DIFFER = frozenset({"read WP_SPEED"})


class Diff:
    def __init__(self) -> None:
        self.found: list[str] = []
        self.checked = 0

    def __call__(self, ok: bool, what: str) -> None:
        self.checked += 1
        if not ok:
            self.found.append(what)

    def near(self, where: str, want: float | None, got: float | None, tol: float) -> None:
        if want is None or got is None:
            self(want is None and got is None, f"{where}: recorded {want}, got {got}")
            return
        self(abs(want - got) <= tol, f"{where}: recorded {want}, got {got} (tolerance {tol})")

    def equal(self, where: str, want: Any, got: Any) -> None:
        self(want == got, f"{where}: recorded {want!r}, got {got!r}")

    def rates(self, where: str, want: dict[str, float], got: dict[str, float]) -> None:
        want_s = {k: v for k, v in want.items() if k not in NOT_STREAMS}
        got_s = {k: v for k, v in got.items() if k not in NOT_STREAMS}
        self.equal(f"{where}: message types", sorted(want_s), sorted(got_s))
        for k in sorted(set(want_s) & set(got_s)):
            self(abs(got_s[k] - want_s[k]) <= RATE_FRAC * want_s[k], f"{where}: {k} at {got_s[k]} Hz, "
                 f"recorded {want_s[k]} Hz (tolerance {RATE_FRAC:.0%})")


def compare(want: dict[str, Any], got: dict[str, Any]) -> list[str]:
    """Every difference between the recorded ``want`` and ``got`` beyond the tolerances."""
    return checks(want, got).found


def checks(want: dict[str, Any], got: dict[str, Any]) -> Diff:
    """All the comparisons made (``.checked``) and the differences found (``.found``)."""
    d = Diff()
    _boot(d, want["boot"], got["boot"])
    for label, hb in want["heartbeat"].items():
        other = got["heartbeat"].get(label)
        for key in ("type", "autopilot", "base_mode", "custom_mode", "system_status", "armed"):
            d.equal(f"HEARTBEAT {label}: {key}", None if hb is None else hb[key], None if other is None else other[key])
    _commands(d, want, got)
    d.equal("SET_MODE message: COMMAND_ACKs", want["set_mode_message"]["acks"], got["set_mode_message"]["acks"])
    d.equal("SET_MODE message: mode after", want["set_mode_message"]["mode_after"],
            got["set_mode_message"]["mode_after"])
    d.equal("REQUEST_MESSAGE: what arrived", want["requested_messages_arrived"], got["requested_messages_arrived"])
    d.equal("AUTOPILOT_VERSION", want["autopilot_version"]["flight_sw_version"],
            got["autopilot_version"]["flight_sw_version"])
    for step, p in want["params"].items():
        q = got["params"].get(step, {})
        d.equal(f"{step}: replies on", p["replies_on"], q.get("replies_on"))
        d.equal(f"{step}: param_type", p["param_type"], q.get("param_type"))
        if step not in VALUE_MAY_DIFFER:
            d.equal(f"{step}: value", p["value"], q.get("value"))
    d.rates("default streams on B", want["streams"]["default_on_B"], got["streams"]["default_on_B"])
    d.rates("asked-for streams on A", want["streams"]["requested_on_A"], got["streams"]["requested_on_A"])
    for key in ("local_position_hz_after", "local_position_hz_after_interval_again"):
        w, g = want["request_data_stream_on_A"][key], got["request_data_stream_on_A"][key]
        d(abs(g - w) <= RATE_FRAC * w, f"REQUEST_DATA_STREAM on A: {key} {g}, recorded {w}")
    _driving(d, want, got)
    _proximity(d, want["proximity"], got["proximity"])
    for part in ("before_b_spoke", "after_both_spoke", "whole_run"):
        for key, value in want["routing"][part].items():
            d.equal(f"routing {part}: {key}", value, got["routing"][part].get(key))
    d.equal("lidar feed steady (no pause over 0.4 s)", True, got["feed"]["steady"])
    return d


def _boot(d: Diff, want: dict[str, Any], got: dict[str, Any]) -> None:
    for key in ("ready_s", "origin_s", "using_gps_s", "ekf_pos_horiz_abs_s", "first_mode_s"):
        d.near(f"boot {key}", want[key], got[key], T_EVENT_S)
    d.equal("boot: first mode", want["first_mode"], got["first_mode"])
    d.near("boot: GPS fix seen", want["gps_fix_changes"][-1][0], got["gps_fix_changes"][-1][0], T_1HZ_S)
    d.equal("boot: GPS fix types", [f for _, f in want["gps_fix_changes"]], [f for _, f in got["gps_fix_changes"]])
    d.near("boot: first LOCAL_POSITION_NED", want["first_local_position_s"], got["first_local_position_s"], T_1HZ_S)
    d.equal("boot: first LOCAL_POSITION_NED x, y", want["first_local_position_m"], got["first_local_position_m"])
    d.equal("boot: EKF_STATUS_REPORT flags in turn", [f for _, f in want["ekf_flag_changes"]],
            [f for _, f in got["ekf_flag_changes"]])
    for (tw, fw), (tg, _) in zip(want["ekf_flag_changes"][1:], got["ekf_flag_changes"][1:], strict=False):
        d.near(f"boot: EKF flags {fw}", tw, tg, T_EVENT_S)
    gw, gg = want["first_global_position"], got["first_global_position"]
    d.near("boot: first GLOBAL_POSITION_INT", gw["t_s"], gg["t_s"], T_1HZ_S)
    d.equal("boot: first GLOBAL_POSITION_INT lat, lon", (gw["lat"], gw["lon"]), (gg["lat"], gg["lon"]))
    texts = {t["text"] for t in got["statustexts"]}
    for text in KEY_TEXTS:
        d(text in texts, f"boot: no {text!r}")


def _results_by_step(record: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for c in record["commands"]:
        out.setdefault(c["step"], []).append(c)
    return out


def _commands(d: Diff, want: dict[str, Any], got: dict[str, Any]) -> None:
    w_steps, g_steps = _results_by_step(want), _results_by_step(got)
    for step, tries in w_steps.items():
        other = g_steps.get(step, [])
        if step == "arm in HOLD, before GPS":   # tried until the IMUs settle; how often depends on timing
            d.equal(f"{step}: last result", tries[-1]["result"], other[-1]["result"] if other else None)
            continue
        d.equal(f"{step}: results", [c["result"] for c in tries], [c["result"] for c in other])
        for c, o in zip(tries, other, strict=False):
            if step in EXACT_TEXT_STEPS:
                d.equal(f"{step}: texts", c["texts"], o["texts"])
            elif step == "send banner":   # the firmware string, its git hash aside
                d(any(t.startswith("ArduRover V4.7.0-dev (") for t in o["texts"]), f"{step}: {o['texts']}")
            elif c["result"] == 4 and c["command"] == 400:
                arm = [t for t in o["texts"] if t.startswith("Arm: ")]
                d(bool(arm), f"{step}: refused without an 'Arm: ' reason ({o['texts']})")
    a, b = want["arm_in_hold_before_gps"], got["arm_in_hold_before_gps"]
    d.equal("armed in HOLD before GPS", (a["armed"], a["gps_yet"]), (b["armed"], b["gps_yet"]))
    d.near("armed before GPS: HEARTBEAT CRITICAL (EKF failsafe) after", a.get("critical_after_s"),
           b.get("critical_after_s"), T_EVENT_S)


def _driving(d: Diff, want: dict[str, Any], got: dict[str, Any]) -> None:
    for part in ("guided_stop", "velocity_only"):
        w, g = want[part], got[part]
        d.near(f"{part}: stop text after the last setpoint", w["stop_text_after_s"], g["stop_text_after_s"], T_STOP_S)
        d.near(f"{part}: at rest after the last setpoint", w["at_rest_after_s"], g["at_rest_after_s"], T_BRAKE_S)
    w, g = want["guided_stop"], got["guided_stop"]
    d(_close(w["measured_speed_mps"], g["measured_speed_mps"], SPEED_FRAC),
      f"speed + turn rate: speed {g['measured_speed_mps']}, recorded {w['measured_speed_mps']}")
    d(_close(w["measured_yaw_rate_radps"], g["measured_yaw_rate_radps"], 0.1),
      f"speed + turn rate: turn rate {g['measured_yaw_rate_radps']}, recorded {w['measured_yaw_rate_radps']}")
    w, g = want["velocity_only"], got["velocity_only"]
    d.near("velocity only: heading within 10 deg after", w["heading_within_10deg_after_s"],
           g["heading_within_10deg_after_s"], T_TURN_S)
    for rec, who in ((w, "recorded"), (g, "got")):
        d(abs(rec["final_heading_error_rad"]) < 0.05, f"velocity only ({who}): heading off the course at the end")
        d(rec["min_forward_speed_mps"] > -0.05, f"velocity only ({who}): reversed ({rec['min_forward_speed_mps']})")
        d(rec["track_error_rad"] is not None and abs(rec["track_error_rad"]) < 0.3,
          f"velocity only ({who}): track {rec['track_error_rad']} rad off the course")
    d(_close(w["late_forward_speed_mps"], g["late_forward_speed_mps"], SPEED_FRAC),
      f"velocity only: forward speed {g['late_forward_speed_mps']}, recorded {w['late_forward_speed_mps']}")


def _close(a: float | None, b: float | None, frac: float) -> bool:
    return a is not None and b is not None and math.isclose(a, b, rel_tol=frac)


def _proximity(d: Diff, want: dict[str, Any], got: dict[str, Any]) -> None:
    d.equal("proximity: ids re-streamed", sorted(want["restream"]), sorted(got["restream"]))
    for i, fields in want["restream"].items():
        d.equal(f"proximity: DISTANCE_SENSOR id {i}", fields, got["restream"].get(i))
    for i, rate in want["restream_rate_hz"].items():
        g = got["restream_rate_hz"].get(i, 0.0)
        d(abs(g - rate) <= RATE_FRAC * rate, f"proximity: id {i} at {g} Hz, recorded {rate} Hz")
    w, g = want["one_sector_stopped"], got["one_sector_stopped"]
    lo, hi = PRX_WINDOW_S
    for rec, who in ((w, "recorded"), (g, "got")):
        t = rec["max_after_s"]
        d(t is not None and lo <= t <= hi, f"proximity ({who}): a stopped sector at max_distance after {t} s, "
          f"not within {lo}-{hi} s")
    for key in ("value_then", "others_unchanged"):
        d.equal(f"proximity, one sector stopped: {key}", w[key], g[key])
    d(abs(g["still_streamed_hz"] - w["still_streamed_hz"]) <= RATE_FRAC * w["still_streamed_hz"],
      f"proximity: the stopped sector streamed at {g['still_streamed_hz']} Hz, recorded {w['still_streamed_hz']}")
    w, g = want["all_stopped"], got["all_stopped"]
    d.near("proximity: last DISTANCE_SENSOR after the feed stops", w["last_distance_sensor_after_s"],
           g["last_distance_sensor_after_s"], T_PRX_GONE_S)
    for key in ("still_streaming_at_end", "ids_seen_after_stop", "any_sent_at_max"):
        d.equal(f"proximity, all stopped: {key}", w[key], g[key])
