"""Vehicle and sensor configuration: TOML under ``configs/``, validated into frozen dataclasses.

``configs/rover.toml`` describes the vehicle (a disc with unicycle kinematics and limits, or with
``steering = "ackermann"`` a car: a rectangle on a kinematic bicycle, ``configs/rover-car.toml``),
names its sensor layout file and sets the planner's parameters. Sensor layouts live in
``configs/sensors/*.toml``. A bad value raises :class:`ConfigError` naming file, key and what
was expected.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rover_iba.errors import ConfigError
from rover_iba.types import FloatArray

STEERING_KINDS = ("skid", "ackermann")


@dataclass(frozen=True)
class BodyBox:
    """A rectangular body in the vehicle frame (x forward, y right) around the pose's point,
    which for a car is the middle of the rear axle (the kinematic bicycle's reference)."""

    front_m: float       # pose point to the front bumper
    rear_m: float        # pose point to the rear bumper
    half_width_m: float

    @property
    def length_m(self) -> float:
        return self.front_m + self.rear_m

    @property
    def centre_ahead_m(self) -> float:
        """How far ahead of the pose point the body's centre is."""
        return 0.5 * (self.front_m - self.rear_m)

    @property
    def circumradius_m(self) -> float:
        """The smallest disc about the pose point that holds the body."""
        return math.hypot(max(self.front_m, self.rear_m), self.half_width_m)


@dataclass(frozen=True)
class VehicleLimits:
    radius_m: float = 0.3            # the disc; for a car, half its width (what a straight corridor needs)
    max_speed_mps: float = 0.44
    max_yaw_rate_radps: float = math.radians(90.0)
    max_accel_mps2: float = 0.5
    max_decel_mps2: float = 1.0
    steering: str = "skid"           # "skid": turns in place; "ackermann": a car (kinematic bicycle)
    min_turn_radius_m: float = 0.0   # car: the rear axle's tightest circle (ArduPilot's TURN_RADIUS)
    wheelbase_m: float = 0.0
    max_steer_rad: float = 0.0       # wheel lock
    can_reverse: bool = False
    max_reverse_speed_mps: float = 0.0
    body: BodyBox | None = None      # the rectangle (car), None: the disc
    steer_rate_ff: float = 0.0       # car: the autopilot's turn-rate feed-forward (ArduPilot ATC_STR_RAT_FF) ...
    steer_rate_p: float = 0.0        # ... and P gain (ATC_STR_RAT_P); both 0: it delivers the rate asked

    @property
    def is_car(self) -> bool:
        return self.steering == "ackermann"


@dataclass(frozen=True)
class Beam:
    """One range sensor or proximity sector: bearing clockwise from the vehicle's nose."""

    bearing_rad: float
    fov_rad: float
    min_range_m: float
    max_range_m: float


@dataclass(frozen=True)
class SensorLayout:
    name: str
    beams: tuple[Beam, ...]
    noise_sigma_frac: float = 0.0   # 1-sigma Gaussian range noise as a fraction of the range
    dropout_prob: float = 0.0       # chance that a reading is missing (reported as NaN)

    def with_noise(self, noise_sigma_frac: float, dropout_prob: float) -> SensorLayout:
        return replace(self, noise_sigma_frac=noise_sigma_frac, dropout_prob=dropout_prob)

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        b = self.beams
        return (np.array([x.bearing_rad for x in b]), np.array([x.fov_rad for x in b]),
                np.array([x.min_range_m for x in b]), np.array([x.max_range_m for x in b]))


@dataclass(frozen=True)
class PlannerSettings:
    name: str = "iba"
    control_rate_hz: float = 10.0
    goal_tolerance_m: float = 0.3
    follow_margin_m: float = 0.45
    min_margin_m: float = 0.08
    max_travel_factor: float = 0.0  # 0 = no cap beyond the planner's own termination rules


ARDUPILOT_LIFETIME_S = 3.0   # Rover/mode_guided.cpp (rover_iba.autopilot.ardupilot.GUIDED_TIMEOUT_S)


@dataclass(frozen=True)
class ServiceSettings:
    """The companion service's link, rates and safety limits (``[link]`` and ``[safety]``)."""

    connect: str = "udp:14550"
    autopilot_system: int | None = 1   # the autopilot's system id (ArduPilot's MAV_SYSID default); None = auto
    autopilot: str = "auto"            # "auto" (from the HEARTBEAT), "ardupilot" or "px4" (rover_iba/autopilot/)
    component_id: int = 191            # MAV_COMP_ID_ONBOARD_COMPUTER
    stream_rate_hz: float = 20.0       # pose, attitude and ranges asked of the autopilot
    autopilot_timeout_s: float = 30.0  # no autopilot HEARTBEAT by then: give up (exit 4)
    ready_timeout_s: float = 120.0     # EKF origin + absolute position (+ arming) by then
    stale_s: float = 0.5               # pose or ranges older than this: zero velocity
    link_timeout_s: float = 1.0        # nothing from the autopilot this long: link lost
    link_lost_exit_s: float = 3.0      # lost this long: stop and exit 4
    signing_key_file: str = ""         # MAVLink 2 signing key (64 hex chars); "" = unsigned link
    range_components: tuple[int, ...] = ()  # components whose ranges are read; () = any of the autopilot's system
    range_memory_s: float = 0.0        # range guard: obstacles seen this recently stay (0 = off, the default)
    pose_jump_margin_m: float = 0.5    # a pose this much farther than drivable is a jump
    pose_freeze_s: float = 1.5         # position unchanged this long while driving: frozen
    # how long the autopilot runs a setpoint on its own: None ("auto") = its own timeout (ArduPilot
    # Rover a fixed 3 s, PX4 COM_OF_LOSS_T + its failsafe's reaction); a number: at least this
    setpoint_lifetime_s: float | None = None
    hold_vanished: bool = True         # a reading that jumps from an obstacle to "nothing" is held (vanish.py)

    @property
    def offline_lifetime_s(self) -> float:
        """The setpoint lifetime where no autopilot is asked (the offline benchmark): the config's,
        or ArduPilot Rover's fixed 3 s under "auto"."""
        return ARDUPILOT_LIFETIME_S if self.setpoint_lifetime_s is None else self.setpoint_lifetime_s


@dataclass(frozen=True)
class MqttSettings:
    """The MQTT bridge (``[mqtt]``; docs/mqtt.md). No ``url``: no bridge. Secrets stay out of
    this file: the password comes from ``password_file`` or ``ROVER_IBA_MQTT_PASSWORD``."""

    url: str = ""                      # mqtt://HOST[:PORT] or mqtts://HOST[:PORT]
    vehicle_id: str = ""
    username: str = ""
    password_file: str = ""            # paths are resolved relative to the config file
    ca_file: str = ""
    cert_file: str = ""
    key_file: str = ""
    state_rate_hz: float = 4.0         # retained state, 2-5 Hz
    scan_rate_hz: float = 2.0          # the scan topic (sensed obstacle points), 0-2 Hz; 0 = off
    keepalive_s: int = 10
    geofence_radius_m: float = 500.0   # goals farther than this from home are refused
    geofence_polygon: tuple[tuple[float, float], ...] = ()  # local NED (north, east) metres
    goal_burst: int = 3
    goal_rate_per_s: float = 2.0


@dataclass(frozen=True)
class RoverConfig:
    vehicle: VehicleLimits = field(default_factory=VehicleLimits)
    sensors: SensorLayout = field(default_factory=lambda: ring_layout("lidar72", 72, 5.0, 0.2, 12.0))
    planner: PlannerSettings = field(default_factory=PlannerSettings)
    source: str = "<defaults>"
    service: ServiceSettings = field(default_factory=ServiceSettings)
    mqtt: MqttSettings = field(default_factory=MqttSettings)


def ring_layout(name: str, count: int, fov_deg: float, min_range_m: float, max_range_m: float,
                first_bearing_deg: float = 0.0, noise_sigma_frac: float = 0.0,
                dropout_prob: float = 0.0) -> SensorLayout:
    step = 360.0 / count
    beams = tuple(Beam(math.radians(((first_bearing_deg + i * step + 180.0) % 360.0) - 180.0),
                       math.radians(fov_deg), min_range_m, max_range_m) for i in range(count))
    return SensorLayout(name, beams, noise_sigma_frac, dropout_prob)


class _Table:
    def __init__(self, source: str, data: Mapping[str, Any], prefix: str, allowed: set[str]) -> None:
        self.source, self.data, self.prefix = source, data, prefix
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ConfigError(source, self.key(unknown[0]),
                              f"unknown key (expected one of {', '.join(sorted(allowed))})")

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def num(self, k: str, default: float, lo: float, hi: float) -> float:
        v = self.data.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(self.source, self.key(k), f"expected a finite number, got {v!r}")
        if not lo <= v <= hi:
            raise ConfigError(self.source, self.key(k), f"expected {lo}..{hi}, got {v!r}")
        return float(v)

    def int_(self, k: str, default: int, lo: int, hi: int) -> int:
        v = self.data.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ConfigError(self.source, self.key(k), f"expected an integer {lo}..{hi}, got {v!r}")
        return v

    def bool_(self, k: str, default: bool) -> bool:
        v = self.data.get(k, default)
        if not isinstance(v, bool):
            raise ConfigError(self.source, self.key(k), f"expected true or false, got {v!r}")
        return v

    def str_(self, k: str, default: str | None = None) -> str:
        v = self.data.get(k, default)
        if not isinstance(v, str) or not v:
            raise ConfigError(self.source, self.key(k), f"expected a non-empty string, got {v!r}")
        return v

    def opt_str(self, k: str) -> str:
        v = self.data.get(k, "")
        if not isinstance(v, str):
            raise ConfigError(self.source, self.key(k), f"expected a string, got {v!r}")
        return v

    def path(self, k: str, base: Path) -> str:
        v = self.opt_str(k)
        return str(base / v) if v else ""

    def polygon(self, k: str) -> tuple[tuple[float, float], ...]:
        v = self.data.get(k, [])
        ok = isinstance(v, list) and (not v or len(v) >= 3) and all(
            isinstance(p, list) and len(p) == 2 and all(
                isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in p) for p in v)
        if not ok:
            raise ConfigError(self.source, self.key(k), "expected at least 3 [north_m, east_m] pairs of numbers")
        return tuple((float(p[0]), float(p[1])) for p in v)

    def sub(self, k: str, allowed: set[str]) -> _Table:
        v = self.data.get(k, {})
        if not isinstance(v, Mapping):
            raise ConfigError(self.source, self.key(k), "expected a table")
        return _Table(self.source, v, self.key(k), allowed)


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(str(path), "<file>", f"cannot read: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), "<toml>", f"not valid TOML: {exc}") from exc


def load_sensor_layout(path: str | Path) -> SensorLayout:
    """A sensor layout: either ``[ring]`` (evenly spaced sectors) or explicit ``[[beams]]``."""
    p = Path(path)
    src = str(p)
    top = _Table(src, _read_toml(p), "", {"name", "description", "ring", "beams", "noise"})
    name = top.str_("name")
    noise = top.sub("noise", {"sigma_frac", "dropout_prob"})
    sigma = noise.num("sigma_frac", 0.0, 0.0, 0.5)
    dropout = noise.num("dropout_prob", 0.0, 0.0, 0.9)
    if "ring" in top.data and "beams" in top.data:
        raise ConfigError(src, "ring", "give either [ring] or [[beams]], not both")
    if "ring" in top.data:
        ring = top.sub("ring", {"count", "fov_deg", "min_range_m", "max_range_m",
                                "first_bearing_deg"})
        lo = ring.num("min_range_m", 0.2, 0.0, 100.0)
        hi = ring.num("max_range_m", 12.0, 0.1, 1000.0)
        if hi <= lo:
            raise ConfigError(src, "ring.max_range_m", f"expected more than min_range_m ({lo})")
        return ring_layout(name, ring.int_("count", 72, 1, 3600), ring.num("fov_deg", 5.0, 0.01, 360.0),
                           lo, hi, ring.num("first_bearing_deg", 0.0, -360.0, 360.0), sigma, dropout)
    raw = top.data.get("beams")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(src, "beams", "expected [ring] or a non-empty [[beams]] array")
    beams = []
    for i, b in enumerate(raw):
        if not isinstance(b, Mapping):
            raise ConfigError(src, f"beams[{i}]", "expected a table")
        t = _Table(src, b, f"beams[{i}]", {"bearing_deg", "fov_deg", "min_range_m", "max_range_m"})
        lo = t.num("min_range_m", 0.2, 0.0, 100.0)
        hi = t.num("max_range_m", 12.0, 0.1, 1000.0)
        if hi <= lo:
            raise ConfigError(src, f"beams[{i}].max_range_m", f"expected more than min_range_m ({lo})")
        beams.append(Beam(math.radians(t.num("bearing_deg", 0.0, -360.0, 360.0)),
                          math.radians(t.num("fov_deg", 5.0, 0.01, 360.0)), lo, hi))
    return SensorLayout(name, tuple(beams), sigma, dropout)


def load_rover_config(path: str | Path, sensors_override: str | Path | None = None) -> RoverConfig:
    """``configs/rover.toml``; ``sensors.layout`` is resolved relative to the file."""
    p = Path(path)
    src = str(p)
    top = _Table(src, _read_toml(p), "", {"vehicle", "sensors", "planner", "link", "safety", "mqtt"})
    vehicle = _vehicle(top.sub("vehicle", set(VEHICLE_KEYS)), src)
    s = top.sub("sensors", {"layout"})
    layout_path = sensors_override or (p.parent / s.str_("layout", "sensors/lidar72.toml"))
    sensors = load_sensor_layout(layout_path)
    pl = top.sub("planner", {"name", "control_rate_hz", "goal_tolerance_m", "follow_margin_m",
                             "min_margin_m", "max_travel_factor"})
    planner = PlannerSettings(
        name=pl.str_("name", "iba"),
        control_rate_hz=pl.num("control_rate_hz", 10.0, 1.0, 50.0),
        goal_tolerance_m=pl.num("goal_tolerance_m", 0.3, 0.05, 10.0),
        follow_margin_m=pl.num("follow_margin_m", 0.45, 0.05, 5.0),
        min_margin_m=pl.num("min_margin_m", 0.08, 0.0, 1.0),
        max_travel_factor=pl.num("max_travel_factor", 0.0, 0.0, 1000.0),
    )
    if planner.min_margin_m >= planner.follow_margin_m:
        raise ConfigError(src, "planner.min_margin_m", "expected less than planner.follow_margin_m")
    ln = top.sub("link", {"connect", "autopilot_system", "autopilot", "component_id", "stream_rate_hz",
                          "autopilot_timeout_s", "ready_timeout_s", "signing_key_file", "range_components"})
    autopilot = ln.data.get("autopilot", "auto")
    if autopilot not in AUTOPILOTS:
        raise ConfigError(src, "link.autopilot", f"expected one of {', '.join(AUTOPILOTS)}, got {autopilot!r}")
    comps = ln.data.get("range_components", [])
    if not isinstance(comps, list) or not all(isinstance(c, int) and not isinstance(c, bool) and 1 <= c <= 255
                                              for c in comps):
        raise ConfigError(src, "link.range_components", f"expected a list of component ids 1..255, got {comps!r}")
    sf = top.sub("safety", {"stale_s", "link_timeout_s", "link_lost_exit_s", "range_memory_s", "pose_jump_margin_m",
                            "pose_freeze_s", "setpoint_lifetime_s", "hold_vanished"})
    service = ServiceSettings(
        connect=ln.str_("connect", "udp:14550"),
        autopilot_system=parse_system_id(ln.data.get("autopilot_system", 1), src, "link.autopilot_system"),
        autopilot=autopilot,
        component_id=ln.int_("component_id", 191, 1, 255),
        stream_rate_hz=ln.num("stream_rate_hz", 20.0, 1.0, 100.0),
        autopilot_timeout_s=ln.num("autopilot_timeout_s", 30.0, 1.0, 3600.0),
        ready_timeout_s=ln.num("ready_timeout_s", 120.0, 1.0, 3600.0),
        stale_s=sf.num("stale_s", 0.5, 0.05, 10.0),
        link_timeout_s=sf.num("link_timeout_s", 1.0, 0.1, 30.0),
        link_lost_exit_s=sf.num("link_lost_exit_s", 3.0, 0.1, 300.0),
        signing_key_file=ln.path("signing_key_file", p.parent),
        range_components=tuple(comps),
        range_memory_s=sf.num("range_memory_s", 0.0, 0.0, 10.0),
        pose_jump_margin_m=sf.num("pose_jump_margin_m", 0.5, 0.05, 100.0),
        pose_freeze_s=sf.num("pose_freeze_s", 1.5, 0.2, 60.0),
        setpoint_lifetime_s=None if sf.data.get("setpoint_lifetime_s", "auto") == "auto"
        else sf.num("setpoint_lifetime_s", 3.0, 0.0, 60.0),
        hold_vanished=sf.bool_("hold_vanished", True),
    )
    return RoverConfig(vehicle, sensors, planner, src, service, _mqtt_settings(top, p.parent))


VEHICLE_KEYS = ("radius_m", "max_speed_mps", "max_yaw_rate_deg_s", "max_accel_mps2", "max_decel_mps2", "steering",
                "min_turn_radius_m", "wheelbase_m", "max_steer_deg", "can_reverse", "max_reverse_speed_mps",
                "length_m", "width_m", "rear_axle_from_back_m", "steer_rate_ff", "steer_rate_p")
CAR_ONLY_KEYS = ("min_turn_radius_m", "wheelbase_m", "max_steer_deg", "steer_rate_ff", "steer_rate_p")
TURN_GEOMETRY_TOLERANCE = 0.05   # min_turn_radius_m and wheelbase_m / tan(max_steer_deg) agree this well


def _vehicle(v: _Table, src: str) -> VehicleLimits:
    """``[vehicle]``: a skid-steer disc (the default) or an Ackermann car (see VehicleLimits)."""
    steering = v.str_("steering", "skid")
    if steering not in STEERING_KINDS:
        raise ConfigError(src, "vehicle.steering", f'expected "skid" or "ackermann", got {steering!r}')
    common = VehicleLimits(
        max_speed_mps=v.num("max_speed_mps", 0.44, 0.01, 20.0),
        max_yaw_rate_radps=math.radians(v.num("max_yaw_rate_deg_s", 90.0, 1.0, 720.0)),
        max_accel_mps2=v.num("max_accel_mps2", 0.5, 0.01, 20.0),
        max_decel_mps2=v.num("max_decel_mps2", 1.0, 0.01, 20.0),
    )
    can_reverse = v.bool_("can_reverse", steering == "ackermann")
    reverse = v.num("max_reverse_speed_mps", 0.3 if can_reverse else 0.0, 0.0, 20.0)
    if can_reverse and reverse <= 0.0:
        raise ConfigError(src, "vehicle.max_reverse_speed_mps", "expected more than 0 when can_reverse is true")
    if not can_reverse and "max_reverse_speed_mps" in v.data and reverse > 0.0:
        raise ConfigError(src, "vehicle.max_reverse_speed_mps", "expected 0 (or no key) when can_reverse is false")
    box = _body(v, src, required=steering == "ackermann")
    if steering == "skid":
        for k in CAR_ONLY_KEYS:
            if k in v.data:
                raise ConfigError(src, f"vehicle.{k}", 'only for steering = "ackermann"')
        radius = v.num("radius_m", 0.3, 0.01, 10.0)
        if box is not None and "radius_m" not in v.data:
            radius = box.circumradius_m   # a skid-steer box turning in place sweeps its circumscribed disc
        return replace(common, radius_m=radius, can_reverse=can_reverse, max_reverse_speed_mps=reverse, body=box)
    assert box is not None
    if "radius_m" in v.data:
        raise ConfigError(src, "vehicle.radius_m", "a car's body is length_m x width_m (radius_m is for the disc)")
    geometry = [k for k in ("min_turn_radius_m", "wheelbase_m", "max_steer_deg") if k in v.data]
    radius_t = v.num("min_turn_radius_m", 0.9, 0.05, 100.0)
    steer = math.radians(v.num("max_steer_deg", 35.0, 1.0, 80.0))
    base = v.num("wheelbase_m", radius_t * math.tan(steer), 0.01, 20.0)
    if len(geometry) == 3:
        implied = base / math.tan(steer)
        if abs(implied - radius_t) > TURN_GEOMETRY_TOLERANCE * radius_t:
            raise ConfigError(src, "vehicle.min_turn_radius_m",
                              f"expected wheelbase_m / tan(max_steer_deg) = {implied:.3f} (within 5 %), "
                              f"got {radius_t:g}")
    elif "min_turn_radius_m" not in v.data:
        radius_t = base / math.tan(steer)
    elif "max_steer_deg" not in v.data and "wheelbase_m" in v.data:
        steer = math.atan(base / radius_t)
    if base > box.length_m:
        raise ConfigError(src, "vehicle.wheelbase_m", f"expected at most the body length ({box.length_m:g} m)")
    return replace(common, radius_m=box.half_width_m, steering=steering, min_turn_radius_m=radius_t,
                         wheelbase_m=base, max_steer_rad=steer, can_reverse=can_reverse,
                         max_reverse_speed_mps=reverse, body=box,
                         steer_rate_ff=v.num("steer_rate_ff", 0.0, 0.0, 10.0),
                         steer_rate_p=v.num("steer_rate_p", 0.0, 0.0, 10.0))


def _body(v: _Table, src: str, required: bool) -> BodyBox | None:
    keys = [k for k in ("length_m", "width_m", "rear_axle_from_back_m") if k in v.data]
    if not keys and not required:
        return None
    if "length_m" not in v.data or "width_m" not in v.data:
        raise ConfigError(src, "vehicle.length_m" if "length_m" not in v.data else "vehicle.width_m",
                          "expected the body as length_m and width_m (and rear_axle_from_back_m)")
    length = v.num("length_m", 0.0, 0.05, 20.0)
    width = v.num("width_m", 0.0, 0.05, 10.0)
    rear = v.num("rear_axle_from_back_m", length / 2, 0.0, length)
    return BodyBox(front_m=length - rear, rear_m=rear, half_width_m=width / 2)


AUTOPILOTS = ("auto", "ardupilot", "px4")   # rover_iba.autopilot.AUTOPILOT_NAMES (config stays import-light)


def parse_system_id(value: object, source: str, key: str) -> int | None:
    """A MAVLink system id 1..255, or "auto" (None: the first autopilot heard, if it is alone)."""
    if value == "auto":
        return None
    if isinstance(value, str) and value.isdigit():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
        raise ConfigError(source, key, f'expected a system id 1..255 or "auto", got {value!r}')
    return value


def _mqtt_settings(top: _Table, base: Path) -> MqttSettings:
    m = top.sub("mqtt", {"url", "vehicle_id", "username", "password_file", "ca_file", "cert_file", "key_file",
                         "state_rate_hz", "scan_rate_hz", "keepalive_s", "geofence_radius_m", "geofence_polygon",
                         "goal_burst", "goal_rate_per_s"})
    return MqttSettings(
        url=m.opt_str("url"),
        vehicle_id=m.opt_str("vehicle_id"),
        username=m.opt_str("username"),
        password_file=m.path("password_file", base),
        ca_file=m.path("ca_file", base),
        cert_file=m.path("cert_file", base),
        key_file=m.path("key_file", base),
        state_rate_hz=m.num("state_rate_hz", 4.0, 2.0, 5.0),
        scan_rate_hz=m.num("scan_rate_hz", 2.0, 0.0, 2.0),
        keepalive_s=m.int_("keepalive_s", 10, 2, 600),
        geofence_radius_m=m.num("geofence_radius_m", 500.0, 1.0, 100_000.0),
        geofence_polygon=m.polygon("geofence_polygon"),
        goal_burst=m.int_("goal_burst", 3, 1, 100),
        goal_rate_per_s=m.num("goal_rate_per_s", 2.0, 0.01, 100.0),
    )
