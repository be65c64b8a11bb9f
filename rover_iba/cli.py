"""``rover-iba``: the companion service on the command line.

    rover-iba --connect udp:14550 --goal 52.4,0             # local NED metres from the EKF origin
    rover-iba --connect tcp:127.0.0.1:5760 --goal-latlon -35.36279,149.16523
    rover-iba --connect /dev/serial0:921600 --mission       # the waypoints stored on the vehicle
    rover-iba --connect udp:14550 --serve --mqtt mqtt://127.0.0.1:1883 --vehicle-id rover1
                                                            # goals from an MQTT broker
    rover-iba --connect udp:14540 --goal 20,5               # a PX4 rover (OFFBOARD), recognised
                                                            # from its HEARTBEAT (--autopilot px4)

Exit codes: 0 goal reached, 1 vehicle not ready or refused, 2 bad usage or config,
3 goal unreachable, 4 link lost, 5 the pilot took control, 130 interrupted. Each ends with one
line saying why.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from rover_iba import memtrace
from rover_iba.autopilot import AUTOPILOT_NAMES
from rover_iba.cli_args import accept_negative_pairs, pair
from rover_iba.clock import Clock
from rover_iba.config import RoverConfig, load_rover_config, parse_system_id
from rover_iba.errors import ConfigError, LinkError
from rover_iba.link.endpoint import Endpoint, parse_endpoint
from rover_iba.link.transport import make_transport
from rover_iba.link.vehicle import Vehicle
from rover_iba.mavlink.signing import Signing, load_key
from rover_iba.planners import PLANNER_NAMES
from rover_iba.service import GoalSpec, Outcome, Service, write_stats
from rover_iba.serving import Serving

if TYPE_CHECKING:
    from rover_iba.mqtt.bridge import BridgeOptions

DEFAULT_CONFIG = Path("configs/rover.toml")


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return json.dumps({"t": round(record.created, 3), "level": record.levelname.lower(),
                           "logger": record.name, "msg": record.getMessage()})


def build_parser() -> argparse.ArgumentParser:
    p = accept_negative_pairs(argparse.ArgumentParser(
        prog="rover-iba", description="Bug-family obstacle avoidance for an ArduPilot or PX4 rover, as a "
        "companion computer service over MAVLink."))
    p.add_argument("--connect", help="udp:PORT, udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, DEVICE:BAUD "
                   "(default: [link] connect of the config)")
    goal = p.add_mutually_exclusive_group(required=True)
    goal.add_argument("--goal", type=pair, metavar="N,E", help="goal in local NED metres from the EKF origin")
    goal.add_argument("--goal-latlon", type=pair, metavar="LAT,LON", help="goal in degrees")
    goal.add_argument("--mission", action="store_true", help="follow the NAV_WAYPOINTs stored on the vehicle")
    goal.add_argument("--serve", action="store_true", help="keep the link and drive to goals from MQTT")
    p.add_argument("--mqtt", metavar="URL", help="with --serve: broker mqtt://HOST[:PORT] or mqtts://HOST[:PORT] "
                   "(default: [mqtt] url of the config); credentials come from the config or environment")
    p.add_argument("--vehicle-id", help="with --serve: this rover's id on the broker (default: [mqtt] vehicle_id)")
    p.add_argument("--mqtt-insecure", action="store_true",
                   help="allow a broker that is not on loopback without TLS")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key file, 64 hex characters (default: [link] signing_key_file)")
    p.add_argument("--target-system", metavar="N|auto",
                   help="the autopilot's MAVLink system id (default: [link] autopilot_system, 1); frames from any "
                        "other system are dropped; auto: the one autopilot heard, refused if there are several")
    p.add_argument("--autopilot", choices=AUTOPILOT_NAMES,
                   help="which autopilot drives the rover (default: [link] autopilot, auto: from its HEARTBEAT, "
                        "MAV_AUTOPILOT 12 = PX4, anything else ArduPilot); docs/px4.md")
    p.add_argument("--config", type=Path, help=f"vehicle and service config (default {DEFAULT_CONFIG} if present)")
    p.add_argument("--planner", choices=PLANNER_NAMES, help="planner (default: the config's, iba)")
    p.add_argument("--rate", type=float, help="control rate in Hz (1-50; default: the config's, 10)")
    p.add_argument("--arm", action="store_true", help="arm the rover (off by default: arming is the operator's call)")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="run the clock K times faster, only to match a simulator started with --speedup K")
    p.add_argument("--stats", type=Path, help="write the run's statistics (JSON) here at the end")
    p.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))
    p.add_argument("--json-logs", action="store_true", help="one JSON object per log line")
    return p


def load_config(args: argparse.Namespace) -> RoverConfig:
    path = args.config or (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    config = load_rover_config(path) if path else RoverConfig()
    if args.connect:
        config = replace(config, service=replace(config.service, connect=args.connect))
    if args.target_system is not None:
        config = replace(config, service=replace(config.service, autopilot_system=parse_system_id(
            args.target_system, "--target-system", "target-system")))
    if args.autopilot:
        config = replace(config, service=replace(config.service, autopilot=args.autopilot))
    if args.signing_key:
        config = replace(config, service=replace(config.service, signing_key_file=str(args.signing_key)))
    if args.rate is not None:
        if not 1.0 <= args.rate <= 50.0:
            raise ConfigError("--rate", "rate", f"expected 1..50 Hz, got {args.rate:g}")
        config = replace(config, planner=replace(config.planner, control_rate_hz=args.rate))
    if args.planner:
        config = replace(config, planner=replace(config.planner, name=args.planner))
    if config.planner.name not in PLANNER_NAMES:
        raise ConfigError(config.source, "planner.name",
                          f"expected one of {', '.join(PLANNER_NAMES)}, got {config.planner.name!r}")
    if not 0 < args.speedup <= 100:
        raise ConfigError("--speedup", "speedup", f"expected 0 < K <= 100, got {args.speedup:g}")
    return config


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if args.json_logs else
                         logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))
    logging.basicConfig(level=args.log_level.upper(), handlers=[handler], force=True)
    try:
        config = load_config(args)
        endpoint = parse_endpoint(config.service.connect)
        key_file = config.service.signing_key_file
        # no unsigned allowlist on the service: it reads no RADIO_STATUS, and an unsigned frame
        # that claims the autopilot's ids must never count as hearing from it
        signing = Signing(load_key(key_file, "signing key"), allow_unsigned=frozenset()) if key_file else None
    except ConfigError as exc:
        print(f"rover-iba: {exc}", file=sys.stderr)
        return int(Outcome.USAGE)
    if (args.mqtt or args.vehicle_id or args.mqtt_insecure) and not args.serve:
        print("rover-iba: --mqtt, --vehicle-id and --mqtt-insecure go with --serve", file=sys.stderr)
        return int(Outcome.USAGE)
    bridge_opts = None
    if args.serve and (args.mqtt or config.mqtt.url):
        try:
            from rover_iba.mqtt.bridge import bridge_options
        except ImportError:
            print("rover-iba: the MQTT bridge needs aiomqtt: pip install 'rover-iba[mqtt]'", file=sys.stderr)
            return int(Outcome.USAGE)
        try:
            bridge_opts = bridge_options(config.mqtt, args.mqtt, args.vehicle_id, args.mqtt_insecure, config.source)
        except ConfigError as exc:
            print(f"rover-iba: {exc}", file=sys.stderr)
            return int(Outcome.USAGE)
    if args.goal:
        spec = GoalSpec(north_m=args.goal[0], east_m=args.goal[1])
    elif args.goal_latlon:
        lat, lon = args.goal_latlon
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            print(f"rover-iba: --goal-latlon: expected latitude -90..90 and longitude -180..180, got {lat},{lon}",
                  file=sys.stderr)
            return int(Outcome.USAGE)
        spec = GoalSpec(lat_deg=lat, lon_deg=lon)
    else:
        spec = GoalSpec(mission=args.mission)
    return asyncio.run(_run(config, endpoint, spec, args, bridge_opts, signing))


async def _run(config: RoverConfig, endpoint: Endpoint, spec: GoalSpec, args: argparse.Namespace,
               bridge_opts: BridgeOptions | None, signing: Signing | None = None) -> int:
    clock = Clock(args.speedup)
    vehicle = Vehicle(make_transport(endpoint), clock, component_id=config.service.component_id,
                      range_max_age_s=config.service.stale_s, signing=signing,
                      range_components=frozenset(config.service.range_components),
                      autopilot_system=config.service.autopilot_system, autopilot=config.service.autopilot)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    service = Service(config, vehicle, clock, arm=args.arm, stop=stop)
    tracing = memtrace.start()   # ROVER_IBA_TRACEMALLOC=FILE: where the memory goes (the soak)
    early = await _open_link(vehicle, stop)
    if early is not None:
        if tracing is not None:
            tracing.cancel()
        await vehicle.close()
        return int(early)
    try:
        if args.serve:
            outcome = await _serve(service, clock, bridge_opts)
        else:
            outcome = await service.run(spec)
    finally:
        if tracing is not None:
            tracing.cancel()
        await vehicle.close()
    if args.stats:
        write_stats(args.stats, service.stats)
    st = service.stats
    print(f"rover-iba: {st.message}: {st.outcome}, {st.time_s:.1f} s, path {st.path_length_m:.1f} m",
          file=sys.stderr, flush=True)
    return int(outcome)


async def _open_link(vehicle: Vehicle, stop: asyncio.Event) -> Outcome | None:
    """Open the link; the run's outcome if it ends here: a link that cannot open, or a signal
    while it opens (a host name still resolving at boot ends the run at once)."""
    starting = asyncio.ensure_future(vehicle.start())
    stopping = asyncio.ensure_future(stop.wait())
    await asyncio.wait({starting, stopping}, return_when=asyncio.FIRST_COMPLETED)
    stopping.cancel()
    if not starting.done():
        starting.cancel()
        with contextlib.suppress(asyncio.CancelledError, LinkError):
            await starting
        return Outcome.INTERRUPTED
    try:
        starting.result()
    except LinkError as exc:
        print(f"rover-iba: {exc}", file=sys.stderr)
        return Outcome.LINK_LOST
    return None


async def _serve(service: Service, clock: Clock, bridge_opts: BridgeOptions | None) -> Outcome:
    serving = Serving(service)
    if bridge_opts is None:
        return await serving.serve()
    from rover_iba.mqtt.bridge import Bridge
    bridge = Bridge(bridge_opts, serving, clock)
    done = asyncio.Event()
    task = asyncio.create_task(bridge.run(done), name="mqtt-bridge")
    try:
        return await serving.serve()
    finally:
        done.set()  # pending events, the last state and online = false, then the connection closes
        mqtt_log = logging.getLogger("rover_iba.mqtt")
        try:
            await asyncio.wait_for(task, 5.0)
        except TimeoutError:
            mqtt_log.warning("MQTT: no clean goodbye within 5 s; the broker will publish the last will")
        except Exception:
            mqtt_log.exception("MQTT: the bridge failed")
        mqtt_log.info("MQTT: %s", dict(sorted(bridge.counts.items())))


if __name__ == "__main__":
    sys.exit(main())
