"""``rover-iba-sitl``: run the simulated ArduPilot Rover.

    rover-iba-sitl --world configs/worlds/paper.toml [--vehicle configs/rover.toml]
        [--tcp 5760] [--out udp:127.0.0.1:14550 ...] [--pty] [--speedup 10] [--seed 1]
        [--trajectory run.csv] [--tlog run.tlog]

It prints one line per endpoint (``tcp:HOST:PORT``, ``pty:PATH``, ``udp:HOST:PORT``) once they
are open, so scripts can wait for them; ``--tcp 0`` picks a free port. Ctrl-C or SIGTERM ends
the run with the trajectory and tlog complete; the run's statistics go to stderr (and to
``--stats`` as JSON).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from pathlib import Path

from rover_iba.config import RoverConfig, load_rover_config
from rover_iba.errors import ConfigError, RoverIbaError
from rover_iba.mavlink.signing import Signing, load_key
from rover_iba.world import World, load_world
from sitl.attach import Attachment, AttachStats, run_attached, sitl_home, stats_json
from sitl.autopilot import Autopilot, BootTimes, check_sensor_layout, sensor_kind
from sitl.params import ParamStore
from sitl.sensor_faults import SensorFault, SensorFaults
from sitl.server import Server


def _udp_address(text: str) -> tuple[str, int]:
    body = text.split(":", 1)[1] if text.startswith(("udp:", "udpout:")) else text
    host, _, port = body.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected udp:HOST:PORT, got {text!r}") from None
    if not host or not 0 < number < 65536:
        raise argparse.ArgumentTypeError(f"expected udp:HOST:PORT, got {text!r}")
    return host, number


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 < v <= 1000:
        raise argparse.ArgumentTypeError(f"expected 0 < value <= 1000, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rover-iba-sitl", description="Simulated ArduPilot Rover over MAVLink 2.")
    p.add_argument("--world", required=True, help="world file (configs/worlds/*.toml)")
    p.add_argument("--vehicle", help="vehicle config (default: built-in, same as configs/rover.toml)")
    p.add_argument("--sensors", help="sensor layout, overriding the vehicle config's")
    p.add_argument("--host", default="127.0.0.1", help="address the TCP server binds (default 127.0.0.1)")
    p.add_argument("--tcp", type=int, default=5760, help="TCP port (default 5760; 0 = any free port)")
    p.add_argument("--no-tcp", action="store_true", help="do not serve TCP")
    p.add_argument("--out", action="append", type=_udp_address, default=[], metavar="udp:HOST:PORT",
                   help="also send to this UDP address (repeatable)")
    p.add_argument("--pty", action="store_true", help="also open a pseudo-terminal and print its path")
    p.add_argument("--speedup", type=_positive, default=1.0, help="simulated seconds per wall second")
    p.add_argument("--physics-hz", type=_positive, default=50.0, help="simulation step rate (default 50)")
    p.add_argument("--seed", type=int, default=1, help="sensor noise seed")
    p.add_argument("--lidar-hz", type=float, default=10.0,
                   help="OBSTACLE_DISTANCE rate of the emulated lidar bridge (lidar layouts; default 10)")
    p.add_argument("--boot", choices=("fast", "ardupilot"), default="fast",
                   help="fast: origin at 4 s, GPS at 6 s; ardupilot: 19.84 s / 42.07 s, as recorded on a "
                        "genuine ArduRover 4.7 SITL")
    p.add_argument("--eeprom", type=Path, help="parameter and mission storage file (kept across restarts)")
    p.add_argument("--param", action="append", type=_param, default=[], metavar="NAME=VALUE",
                   help="a parameter's value for this run, over the stored one (e.g. INITIAL_MODE=4); repeatable")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing with this key (64 hex characters): sign every frame, drop unsigned ones")
    p.add_argument("--sensor-fault", action="append", type=_sensor_fault, default=[], metavar="KIND[:k=v,...]",
                   help="make the sensors or the pose lie (sitl/sensor_faults.py: noise, dropout, stuck, false_free, "
                        "spurious, stop, gps_jump, pose_freeze); repeatable")
    p.add_argument("--trajectory", type=Path, help="ground-truth CSV")
    p.add_argument("--tlog", type=Path, help="telemetry log")
    p.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    p.add_argument("--stats", type=Path, help="write the run's statistics as JSON")
    p.add_argument("--attach", metavar="ENDPOINT",
                   help="be the range sensors of another SITL (ArduPilot's own): tcp:HOST:PORT of one of its "
                        "serial ports, or udp:PORT where its udpclient sends (sitl/attach.py, docs/sitl.md)")
    p.add_argument("--ranges-to", type=_udp_address, metavar="udp:HOST:PORT",
                   help="with --attach: send the ranges to this UDP address (the companion's port, as a lidar "
                        "bridge behind mavlink-router reaches it) instead of to the attached SITL; for PX4, which "
                        "neither forwards nor re-streams them")
    p.add_argument("--print-home", action="store_true",
                   help="print the --home LAT,LON,ALT,HEADING that puts another SITL at the world's start, and exit")
    return p


def _sensor_fault(text: str) -> SensorFault:
    try:
        return SensorFault.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name:
            raise ValueError
        return name.strip().upper(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        world = load_world(args.world)
        config = (load_rover_config(args.vehicle, args.sensors) if args.vehicle
                  else RoverConfig() if not args.sensors else _with_sensors(args.sensors))
        check_sensor_layout(config)
        params = ParamStore(args.eeprom)
        key = load_key(args.signing_key, "--signing-key") if args.signing_key else None
        for name, value in args.param:
            if (why := params.override(name, value)) is not None:
                raise ConfigError("--param", name, why)
    except RoverIbaError as exc:
        print(f"rover-iba-sitl: {exc}", file=sys.stderr)
        return 2
    if args.print_home:
        print("{:.7f},{:.7f},{:g},{:g}".format(*sitl_home(world)))
        return 0
    faults = SensorFaults(tuple(args.sensor_fault))
    if args.attach:
        return _attach(world, config, faults, args, key)
    boot = BootTimes.like_ardupilot() if args.boot == "ardupilot" else BootTimes()
    ap = Autopilot(world, config, params, boot, args.seed, args.lidar_hz, faults)
    for warning in params.load_errors:
        print(f"rover-iba-sitl: {warning}", file=sys.stderr)
    try:
        return asyncio.run(_serve(ap, args, key))
    except OSError as exc:
        print(f"rover-iba-sitl: {exc}", file=sys.stderr)
        return 1


def _attach(world: World, config: RoverConfig, faults: SensorFaults, args: argparse.Namespace,
            key: bytes | None) -> int:
    logging.basicConfig(level=logging.INFO, format="rover-iba-sitl: %(message)s", stream=sys.stderr)
    att = Attachment(world, config, sensor_kind(config), faults, args.seed, args.lidar_hz)

    async def attached() -> AttachStats:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        where = f", ranges to udp:{args.ranges_to[0]}:{args.ranges_to[1]}" if args.ranges_to else ""
        print(f"rover-iba-sitl: attached to {args.attach}: world {world.name}, sensors {config.sensors.name} "
              f"({att.kind}){where}", flush=True)
        signing = Signing(key, link_id=0) if key is not None else None
        ranges_to = f"udpout:{args.ranges_to[0]}:{args.ranges_to[1]}" if args.ranges_to else None
        return await run_attached(att, args.attach, args.trajectory, stop, args.duration, signing, ranges_to)

    try:
        stats = asyncio.run(attached())
    except (OSError, RoverIbaError) as exc:
        print(f"rover-iba-sitl: {exc}", file=sys.stderr)
        return 1
    if args.stats:
        args.stats.write_text(stats_json(stats) + "\n", encoding="utf-8")
    print(f"rover-iba-sitl: detached: {stats.sim_s:.1f} s of the SITL in {stats.wall_s:.1f} s "
          f"(x{stats.speedup_achieved:.2f}), pose from {stats.pose_source or 'nothing'}, "
          f"{stats.collisions} collisions", file=sys.stderr, flush=True)
    return 0


def _with_sensors(path: str) -> RoverConfig:
    from dataclasses import replace

    from rover_iba.config import load_sensor_layout
    return replace(RoverConfig(), sensors=load_sensor_layout(path))


async def _serve(ap: Autopilot, args: argparse.Namespace, key: bytes | None = None) -> int:
    server = Server(ap, args.speedup, args.physics_hz, args.trajectory, args.tlog, key)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, server.stop_event.set)
    try:
        await server.open(args.host, None if args.no_tcp else args.tcp, args.out, args.pty)
        if server.tcp_address:
            print(f"rover-iba-sitl: tcp:{server.tcp_address[0]}:{server.tcp_address[1]}", flush=True)
        for host, port in args.out:
            print(f"rover-iba-sitl: udp:{host}:{port}", flush=True)
        if server.pty_path:
            print(f"rover-iba-sitl: pty:{server.pty_path}", flush=True)
        print(f"rover-iba-sitl: world {ap.world.name}, sensors {ap.config.sensors.name} ({ap.sensor_kind}), "
              f"speedup {args.speedup:g}", flush=True)
        await server.run(args.duration)
    finally:
        stats = server.close()
        if args.stats:
            args.stats.write_text(server.stats_json() + "\n", encoding="utf-8")
        print(f"rover-iba-sitl: stopped: {stats.sim_s:.1f} s simulated in {stats.wall_s:.1f} s "
              f"(x{stats.speedup_achieved:.2f}), {stats.collisions} collisions, "
              f"{stats.bad_frames} bad frames", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
