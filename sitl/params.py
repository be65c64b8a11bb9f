"""The parameters the SITL exposes: a real subset of ArduPilot Rover 4.7's, each one used.

Names, defaults, types and documented ranges follow ArduPilot Rover 4.7 (``Rover/Parameters.cpp``,
``libraries/GCS_MAVLink/GCS.cpp`` for ``MAV_SYSID`` / ``MAV_GCS_SYSID`` / ``MAV_OPTIONS``, which
4.5 and 4.6 call ``SYSID_THISMAV`` / ``SYSID_MYGCS`` / ``SYSID_ENFORCE``,
``libraries/AP_Arming/AP_Arming.cpp``, ``libraries/AR_WPNav/AR_WPNav.cpp``,
``libraries/AP_Proximity/AP_Proximity_Params.cpp``). Rover has no ``GUID_TIMEOUT``: its GUIDED
target timeout is a fixed 3 s (``Rover/mode_guided.cpp``).

A write over MAVLink behaves as ``GCS_MAVLINK::handle_param_set`` and ``AP_Param::set_float``
(``libraries/GCS_MAVLink/GCS_Param.cpp``, ``libraries/AP_Param/AP_Param.cpp``): an unknown name or
a non-finite value is dropped without a reply; the documented range is *not* enforced; an integer
parameter takes the value plus 0.01 (away from zero) truncated, clamped to its C type. Only the
command line (``--param``) checks the documented range, to catch typos.
With a storage file (``--eeprom``) every write is saved at once, as ArduPilot writes its EEPROM.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from rover_iba.mavlink.dialect import mavlink

FLOAT, INT8, INT16, INT32 = "float", "int8", "int16", "int32"
_TYPE_LIMITS = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-2147483648, 2147483647)}
_MAV_TYPES = {FLOAT: mavlink.MAV_PARAM_TYPE_REAL32, INT8: mavlink.MAV_PARAM_TYPE_INT8,
              INT16: mavlink.MAV_PARAM_TYPE_INT16, INT32: mavlink.MAV_PARAM_TYPE_INT32}
MAV_OPTIONS_ENFORCE_GCS_SYSID = 1   # MAV_OPTIONS bit 0 (GCS::Option::GCS_SYSID_ENFORCE)
FS_OPTIONS_ACTIVE_IN_HOLD = 1       # FS_OPTIONS bit 0
PRX_TYPE_MAVLINK = 2                # PRX1_TYPE: ranges come in over MAVLink (AP_Proximity_MAV)
PRX_TYPE_SITL = 10                  # PRX1_TYPE: the simulator's own sensor (here: the world's ray casts)


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    lo: float
    hi: float
    kind: str
    doc: str

    @property
    def integer(self) -> bool:
        return self.kind != FLOAT


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("ARMING_CHECK", 1, 0, 0x7FFFFFFF, INT32, "0 skips the pre-arm checks"),
    ParamSpec("ARMING_NEED_LOC", 0, 0, 1, INT8, "1: arming needs a position estimate in every mode"),
    ParamSpec("FS_ACTION", 2, 0, 6, INT8, "failsafe action: 0 nothing, 1 RTL, 2 Hold, 3/4 SmartRTL, 5 disarm, 6 Loiter "
                                           "(RTL and SmartRTL act as Hold here)"),
    ParamSpec("FS_GCS_ENABLE", 0, 0, 2, INT8, "1: failsafe when MAV_GCS_SYSID's heartbeat stops"),
    ParamSpec("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0, FLOAT, "s; GCS heartbeat silence before the failsafe starts"),
    ParamSpec("FS_OPTIONS", 0, 0, 1, INT32, "bit 0: failsafes act in Hold too"),
    ParamSpec("FS_TIMEOUT", 1.5, 1.0, 100.0, FLOAT, "s; a failsafe condition lasts this long before its action"),
    ParamSpec("INITIAL_MODE", 0, 0, 16, INT8, "mode after boot (0 MANUAL, 4 HOLD, 15 GUIDED)"),
    ParamSpec("MAV_GCS_SYSID", 255, 1, 255, INT16, "ground station system id (SYSID_MYGCS before 4.7)"),
    ParamSpec("MAV_OPTIONS", 0, 0, 1, INT16, "bit 0: only MAV_GCS_SYSID is listened to (SYSID_ENFORCE before 4.7)"),
    ParamSpec("MAV_SYSID", 1, 1, 255, INT16, "this vehicle's system id, next reboot on (SYSID_THISMAV before 4.7)"),
    ParamSpec("PRX1_TYPE", PRX_TYPE_SITL, 0, 18, INT8, "proximity: 10 the world's ray casts, 2 MAVLink from a "
                                                        "companion, 0 none"),
    ParamSpec("WP_RADIUS", 2.0, 0.0, 100.0, FLOAT, "m; a position target is reached this close"),
    ParamSpec("WP_SPEED", 2.0, 0.0, 100.0, FLOAT, "m/s; GUIDED speed cap; 0 fails pre-arm"),
)
_BY_NAME = {s.name: s for s in SPECS}


def param_type(spec: ParamSpec) -> int:
    return int(_MAV_TYPES[spec.kind])


def stored_value(spec: ParamSpec, value: float) -> float:
    """What ArduPilot stores for a written value (``AP_Param::set_float``)."""
    if spec.kind == FLOAT:
        return float(value)
    lo, hi = _TYPE_LIMITS[spec.kind]
    v = value + (0.01 if value >= 0 else -0.01)
    return float(math.trunc(min(max(v, lo), hi)))


class ParamStore:
    """Parameter values, ArduPilot's write rules, and optional file persistence."""

    def __init__(self, storage: Path | None = None) -> None:
        self.storage = storage
        self.values = {s.name: float(s.default) for s in SPECS}
        self.load_errors: list[str] = []
        if storage is not None and storage.exists():
            self._load(storage)

    def _load(self, path: Path) -> None:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            params = data.get("params", {}) if isinstance(data, dict) else {}
        except (OSError, ValueError) as exc:
            self.load_errors.append(f"{path}: unreadable ({exc}); using defaults")
            return
        for name, value in params.items():   # what was written is read back, in range or not
            spec = _BY_NAME.get(name)
            if spec is not None and isinstance(value, int | float) and not isinstance(value, bool) \
                    and math.isfinite(value):
                self.values[name] = stored_value(spec, float(value))
            else:
                self.load_errors.append(f"{path}: {name}={value!r} ignored")

    def saved_extra(self) -> dict[str, object]:
        """The rest of the storage file (e.g. the mission), for callers that store more."""
        if self.storage is None or not self.storage.exists():
            return {}
        try:
            data = json.loads(self.storage.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        return {k: v for k, v in data.items() if k != "params"} if isinstance(data, dict) else {}

    def save(self, extra: dict[str, object] | None = None) -> None:
        if self.storage is None:
            return
        data: dict[str, object] = self.saved_extra()
        data.update(extra or {})
        data["params"] = {k: v for k, v in self.values.items() if v != _BY_NAME[k].default}
        tmp = self.storage.with_suffix(self.storage.suffix + ".tmp")
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True), encoding="utf-8")
        os.replace(tmp, self.storage)

    @staticmethod
    def spec(name: str) -> ParamSpec | None:
        return _BY_NAME.get(name)

    @staticmethod
    def check(name: str, value: object) -> str | None:
        """Why a ``--param`` value is refused, or None. Stricter than a MAVLink write: the
        documented range is checked, as a guard against typos on the command line."""
        spec = _BY_NAME.get(name)
        if spec is None:
            return "unknown parameter"
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            return "not a finite number"
        if not spec.lo <= float(value) <= spec.hi:
            return f"out of range {spec.lo:g}..{spec.hi:g}"
        return None

    def set(self, name: str, value: float) -> bool:
        """A MAVLink PARAM_SET: False (and nothing changes) for an unknown name or a non-finite
        value, which ArduPilot drops without a reply; otherwise stored, range or not."""
        spec = _BY_NAME.get(name)
        if spec is None or not math.isfinite(value):
            return False
        self.values[name] = stored_value(spec, value)
        self.save()
        return True

    def override(self, name: str, value: float) -> str | None:
        """A start-up value (``--param``): applied over the stored one, not written back."""
        reason = self.check(name, value)
        if reason is None:
            self.values[name] = stored_value(_BY_NAME[name], value)
        return reason

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def index(self, name: str) -> int:
        return [s.name for s in SPECS].index(name)
