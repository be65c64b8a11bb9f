"""Arming checks, mode-entry checks and the GCS and EKF failsafes, as Rover 4.7 has them.

Sources (ArduPilot 4.7): ``Rover/AP_Arming_Rover.cpp`` (position checks only when
``ARMING_NEED_LOC`` is 1 or the mode needs a position or velocity; "WP_SPEED too low";
"Mode not armable"), ``libraries/AP_Arming/AP_Arming.cpp`` (failures of an arming attempt are
prefixed "Arm: ", the periodic report "PreArm: ", every 30 s while disarmed, or 4 s after the
result changes), ``Rover/mode.cpp`` (``Mode::enter``: no checks while disarmed; armed, a mode
that needs a position needs ``ekf_position_ok``), ``Rover/ekf_check.cpp`` (armed with an origin
but no good position for 1 s: EKF failsafe, Hold if the mode needs a position; cleared with
"EKF failsafe cleared"), ``Rover/Rover.cpp`` ``gcs_failsafe_check`` and ``Rover/failsafe.cpp``
(``MAV_GCS_SYSID`` silent for ``FS_GCS_TIMEOUT``, then ``FS_TIMEOUT`` more; never if it was
never heard; not in Hold unless ``FS_OPTIONS`` bit 0; no armed condition).

What fails an arming before the IMUs have settled is the genuine SITL's text ("Gyros
inconsistent", seen until ~24 s after boot there); the other texts are ArduPilot's own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from rover_iba.mavlink.dialect import RoverMode, mavlink
from sitl.modes import MODES
from sitl.params import FS_OPTIONS_ACTIVE_IN_HOLD, ParamStore

PREARM_DISPLAY_S = 30.0
PREARM_CHANGE_S = 4.0
EKF_CHECK_S = 1.0              # EKF_CHECK_ITERATIONS_MAX at 10 Hz


class Vehicle(Protocol):
    """What the checks read of the simulated autopilot (``sitl.autopilot.Autopilot``)."""

    t_s: float
    params: ParamStore
    mode: RoverMode
    armed: bool
    ready: bool
    origin_set: bool
    gps_used: bool
    ekf_failsafe: bool

    @property
    def imu_settled(self) -> bool: ...

    def proximity_ok(self) -> bool: ...

    def say(self, severity: int, text: str) -> None: ...

    def change_mode(self, mode: RoverMode, reason: str) -> bool: ...

    def disarm(self) -> None: ...


def arming_failures(v: Vehicle) -> list[str]:
    """Every reason arming would fail now, without the "Arm: " / "PreArm: " prefix."""
    if int(v.params["ARMING_CHECK"]) == 0:
        return []
    out: list[str] = []
    if not v.imu_settled:
        out.append("Gyros inconsistent")
    if not v.proximity_ok():
        out.append("PRX1: No Data")
    if v.params["WP_SPEED"] <= 0:
        out.append("WP_SPEED too low")
    info = MODES[v.mode]
    if int(v.params["ARMING_NEED_LOC"]) or info.requires_position or info.requires_velocity:
        if not v.origin_set:
            out.append("AHRS: waiting for home")
        elif not v.gps_used:
            out.append("AHRS: not using configured AHRS type")
        elif v.ekf_failsafe:
            out.append("EKF failsafe")
    if not info.allows_arming:
        out.append("Mode not armable")
    return out


def position_ok(v: Vehicle) -> bool:
    """``Rover::ekf_position_ok`` while armed: an absolute position, not constant-position mode."""
    return v.gps_used


def velocity_ok(v: Vehicle) -> bool:
    """The EKF has a horizontal velocity (from the tilt alignment on, in the genuine SITL)."""
    return v.imu_settled or v.gps_used


def can_enter(v: Vehicle, mode: RoverMode) -> bool:
    """``Mode::enter``: anything goes while disarmed; armed, the mode's needs must be met."""
    if not v.armed:
        return True
    info = MODES[mode]
    ok = position_ok(v) and not v.ekf_failsafe
    if info.requires_position and not ok:
        return False
    return not (info.requires_velocity and not ok and not velocity_ok(v))


@dataclass
class Failsafes:
    """The periodic part: pre-arm reports, the EKF check and the GCS failsafe."""

    last_prearm_report_s: float = 0.0
    last_prearm_ok: bool | None = None
    ekf_bad_since_s: float | None = None
    ekf_good_since_s: float | None = None
    gcs_heard_s: float | None = None
    gcs_silent_since_s: float | None = None
    gcs_triggered: bool = False

    def gcs_heartbeat(self, t_s: float) -> None:
        self.gcs_heard_s = t_s

    def step(self, v: Vehicle) -> None:
        if not v.ready:
            return
        self._prearm(v)
        self._ekf(v)
        self._gcs(v)

    def _prearm(self, v: Vehicle) -> None:
        if v.armed:
            return
        failures = arming_failures(v)
        ok = not failures
        changed = self.last_prearm_ok is not None and ok != self.last_prearm_ok
        self.last_prearm_ok = ok
        due = (v.t_s - self.last_prearm_report_s > PREARM_DISPLAY_S
               or (changed and v.t_s - self.last_prearm_report_s > PREARM_CHANGE_S))
        if due:
            self.last_prearm_report_s = v.t_s
            for why in failures:
                v.say(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {why}")

    def _ekf(self, v: Vehicle) -> None:
        if not v.origin_set:
            return
        if not v.armed:
            self.ekf_bad_since_s = self.ekf_good_since_s = None
            if v.ekf_failsafe:
                v.ekf_failsafe = False
                v.say(mavlink.MAV_SEVERITY_CRITICAL, "EKF failsafe cleared")
            return
        if not position_ok(v):
            self.ekf_good_since_s = None
            if self.ekf_bad_since_s is None:
                self.ekf_bad_since_s = v.t_s
            if not v.ekf_failsafe and v.t_s - self.ekf_bad_since_s >= EKF_CHECK_S:
                v.ekf_failsafe = True
                if MODES[v.mode].requires_position:
                    v.change_mode(RoverMode.HOLD, "EKF failsafe")
                    v.say(mavlink.MAV_SEVERITY_CRITICAL, "EKF failsafe")
            return
        self.ekf_bad_since_s = None
        if v.ekf_failsafe:
            if self.ekf_good_since_s is None:
                self.ekf_good_since_s = v.t_s
            if v.t_s - self.ekf_good_since_s >= EKF_CHECK_S:
                v.ekf_failsafe = False
                v.say(mavlink.MAV_SEVERITY_CRITICAL, "EKF failsafe cleared")

    def _gcs(self, v: Vehicle) -> None:
        p = v.params
        if not int(p["FS_GCS_ENABLE"]) or self.gcs_heard_s is None:
            return
        silent = v.t_s - self.gcs_heard_s >= p["FS_GCS_TIMEOUT"]
        if not silent:
            if self.gcs_triggered:
                v.say(mavlink.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")
            self.gcs_silent_since_s = None
            self.gcs_triggered = False
            return
        if self.gcs_silent_since_s is None:
            self.gcs_silent_since_s = v.t_s
        in_hold_ok = v.mode is not RoverMode.HOLD or int(p["FS_OPTIONS"]) & FS_OPTIONS_ACTIVE_IN_HOLD
        if (not self.gcs_triggered and v.t_s - self.gcs_silent_since_s > p["FS_TIMEOUT"]
                and v.mode is not RoverMode.RTL and in_hold_ok):
            self.gcs_triggered = True
            v.say(mavlink.MAV_SEVERITY_WARNING, "GCS Failsafe")
            self._action(v, int(p["FS_ACTION"]))

    @staticmethod
    def _action(v: Vehicle, action: int) -> None:
        """FS_ACTION; RTL and SmartRTL are not simulated, so they fall through to Hold as they
        do in ArduPilot when they cannot be entered."""
        if action == 0:
            return
        if action == 5:
            v.disarm()
            return
        if action == 6 and v.change_mode(RoverMode.LOITER, "failsafe"):
            return
        v.change_mode(RoverMode.HOLD, "failsafe")
