"""The parameters the SITL exposes: a real subset of ArduPilot Rover's, each one used.

Names, defaults and ranges follow ArduPilot Rover 4.x (``Rover/Parameters.cpp``). Values are
floats on the wire (PARAM_VALUE is float-typed); integer parameters are reported with their
integer MAV_PARAM_TYPE and rounded on write. With a storage file (``--eeprom``) every accepted
write is saved at once, as ArduPilot writes its EEPROM, and read back at the next start.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from rover_iba.mavlink.dialect import mavlink


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    lo: float
    hi: float
    integer: bool
    doc: str


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("ARMING_CHECK", 1, 0, 0x7FFFFFFF, True, "0 skips the pre-arm checks"),
    ParamSpec("CRUISE_SPEED", 2.0, 0.0, 100.0, False, "m/s; GUIDED speed cap when WP_SPEED is 0"),
    ParamSpec("FS_ACTION", 2, 0, 6, True, "failsafe action: 0 nothing, 1 RTL, 2 Hold (RTL acts as Hold here)"),
    ParamSpec("FS_GCS_ENABLE", 0, 0, 2, True, "1: failsafe when the GCS heartbeat stops for FS_TIMEOUT"),
    ParamSpec("FS_TIMEOUT", 1.5, 1.0, 100.0, False, "s; GCS heartbeat silence before the failsafe"),
    ParamSpec("GUID_TIMEOUT", 3.0, 0.1, 5.0, False, "s; a GUIDED velocity target older than this stops the rover"),
    ParamSpec("INITIAL_MODE", 0, 0, 16, True, "mode after boot (0 MANUAL, 4 HOLD, 15 GUIDED)"),
    ParamSpec("SYSID_ENFORCE", 0, 0, 1, True, "1: accept commands only from SYSID_MYGCS and our own system"),
    ParamSpec("SYSID_MYGCS", 255, 1, 255, True, "ground station system id (for FS_GCS_ENABLE)"),
    ParamSpec("SYSID_THISMAV", 1, 1, 255, True, "this vehicle's system id (takes effect after a reboot)"),
    ParamSpec("WP_RADIUS", 2.0, 0.0, 100.0, False, "m; a position target is reached this close"),
    ParamSpec("WP_SPEED", 0.0, 0.0, 100.0, False, "m/s; GUIDED speed cap, 0 = use CRUISE_SPEED"),
)
_BY_NAME = {s.name: s for s in SPECS}


def param_type(spec: ParamSpec) -> int:
    return int(mavlink.MAV_PARAM_TYPE_INT32 if spec.integer else mavlink.MAV_PARAM_TYPE_REAL32)


class ParamStore:
    """Parameter values with range checks and optional file persistence."""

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
        for name, value in params.items():
            if self.check(name, value) is None:
                self.values[name] = self._coerce(name, float(value))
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
        """Why a write would be refused, or None if it is acceptable."""
        spec = _BY_NAME.get(name)
        if spec is None:
            return "unknown parameter"
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            return "not a finite number"
        if not spec.lo <= float(value) <= spec.hi:
            return f"out of range {spec.lo:g}..{spec.hi:g}"
        return None

    @staticmethod
    def _coerce(name: str, value: float) -> float:
        return float(round(value)) if _BY_NAME[name].integer else value

    def set(self, name: str, value: float) -> str | None:
        """Apply a write; returns the refusal reason or None."""
        reason = self.check(name, value)
        if reason is None:
            self.values[name] = self._coerce(name, value)
            self.save()
        return reason

    def override(self, name: str, value: float) -> str | None:
        """A start-up value (``--param``): applied over the stored one, not written back."""
        reason = self.check(name, value)
        if reason is None:
            self.values[name] = self._coerce(name, value)
        return reason

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def index(self, name: str) -> int:
        return [s.name for s in SPECS].index(name)
