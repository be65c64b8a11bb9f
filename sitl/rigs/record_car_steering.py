"""Record how a genuine ArduRover SITL's car (``--model rover``) turns speed + turn-rate targets.

    python -m sitl.rigs.record_car_steering --out tests/fixtures/ardupilot-rover-car-steering.json
    python -m sitl.rigs.record_car_steering --bundled --out out/bundled-car.json

ArduPilot's SITL is run as ``sitl/rigs/record_ardupilot.py`` runs it (scratch directory, two
UDP client serial ports to 127.0.0.1, ended by its PID) but with the default car model and only
``rover.parm`` (no ``rover-skid.parm``), and :mod:`sitl.rigs.car_steering_script` is run once.
``--bundled`` runs the same script against the bundled SITL with ``configs/rover-car.toml`` in
this process, lock-stepped (no figure depends on the host's load).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from rover_iba.config import load_rover_config
from rover_iba.world import load_world
from sitl.autopilot import BootTimes
from sitl.ports import free_udp_port
from sitl.rigs.car_steering_script import run_car_script
from sitl.rigs.fidelity_script import open_wire
from sitl.rigs.lockstep import lockstep_wire
from sitl.rigs.record_ardupilot import (
    BUNDLED_PARAMS,
    BUNDLED_WORLD,
    DEFAULT_SPEEDUP,
    EXTRA_PARAMS,
    HOME,
    ROOT,
    _end,
    _scratch,
    pick_instance,
)

CAR_CONFIG = ROOT / "configs" / "rover-car.toml"
SCRIPT_MAX_SPEED_MPS = 1.0


def _header(what: str, command: list[str], speedup: float) -> dict[str, Any]:
    return {"what": what, "command": command, "speedup": speedup, "script": "sitl/rigs/car_steering_script.py",
            "times": "simulated seconds (the autopilot's time_boot_ms)"}


def record_genuine_car(binary: Path, defaults: Path, speedup: float = DEFAULT_SPEEDUP,
                       seed: int | None = None, workdir: Path | None = None) -> dict[str, Any]:
    wire, port_a, port_b = open_wire()
    with _scratch(workdir) as scratch:
        extra = scratch / "car-extra.parm"
        extra.write_text(EXTRA_PARAMS)
        cmd = [str(binary), "--model", "rover", "--speedup", f"{speedup:g}", "--home", HOME,
               "--defaults", f"{defaults},{extra}", "-I", str(pick_instance(random.Random(seed))),
               "--serial0", f"udpclient:127.0.0.1:{port_a}", "--serial1", f"udpclient:127.0.0.1:{port_b}",
               "--serial2", "none", "--rc-in-port", str(free_udp_port())]
        with open(scratch / "ardurover.log", "wb") as log:
            proc = subprocess.Popen(cmd, cwd=scratch, stdout=log, stderr=subprocess.STDOUT)
        try:
            body = run_car_script(wire)
        finally:
            _end(proc)
            wire.close()
    shown = [Path(cmd[0]).name, *(c.replace(str(scratch), "<scratch>") for c in cmd[1:])]
    return {"header": {**_header("genuine ArduRover SITL, car model", shown, speedup),
                       "extra_defaults": EXTRA_PARAMS.strip()}, **body}


def record_bundled_car() -> dict[str, Any]:
    """The bundled SITL's car; its speed cap raised to the script's 1 m/s (ArduPilot's SITL car is
    capped by WP_SPEED, 5 m/s in rover.parm), nothing else changed."""
    world = load_world(BUNDLED_WORLD)
    config = load_rover_config(CAR_CONFIG)
    config = replace(config, vehicle=replace(config.vehicle, max_speed_mps=SCRIPT_MAX_SPEED_MPS))
    wire, _ = lockstep_wire(world, dict(BUNDLED_PARAMS), BootTimes.like_ardupilot(), config=config)
    body = run_car_script(wire)
    return {"header": _header("bundled SITL car, in process", ["(lock-step)", "--vehicle", "configs/rover-car.toml"],
                              0.0), **body}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.record_car_steering", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--sitl", type=Path, default=None, help="ardurover binary (default: $ARDUPILOT_ROVER_SITL)")
    p.add_argument("--defaults", type=Path, default=None, help="rover.parm (default: $ARDUPILOT_ROVER_DEFAULTS)")
    p.add_argument("--bundled", action="store_true", help="record the bundled SITL's car instead")
    p.add_argument("--speedup", type=float, default=DEFAULT_SPEEDUP)
    p.add_argument("--seed", type=int, default=None)
    args = p.parse_args(argv)
    if args.bundled:
        record = record_bundled_car()
    else:
        binary = args.sitl or Path(os.environ.get("ARDUPILOT_ROVER_SITL", "/nonexistent"))
        if not binary.exists():
            p.error("no ArduRover SITL: give --sitl or set ARDUPILOT_ROVER_SITL")
        defaults = args.defaults or Path(os.environ.get("ARDUPILOT_ROVER_DEFAULTS", "") or
                                         binary.with_name("rover.parm"))
        record = record_genuine_car(binary, defaults, args.speedup, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    print(f"record_car_steering: {args.out} ({record['header']['what']}, {record['end_s']} s simulated)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
