"""Record what a genuine ArduRover SITL does, for the bundled SITL's fidelity test.

    python -m sitl.rigs.record_ardupilot --out tests/fixtures/ardupilot-rover-4.7.json
    python -m sitl.rigs.record_ardupilot --bundled --out out/bundled.json   # the same script, bundled SITL

Starts ArduPilot's own ``ardurover`` (``--sitl`` or ``$ARDUPILOT_ROVER_SITL``; defaults files from
``--defaults`` or ``$ARDUPILOT_ROVER_DEFAULTS``, comma-separated, else ``rover.parm`` and
``rover-skid.parm`` beside the binary) in a scratch directory, with ``--serial0`` and
``--serial1`` as UDP clients of the two ports the script listens on (127.0.0.1 only) and an
extra defaults file with ``PRX1_TYPE 2``, runs :mod:`sitl.rigs.fidelity_script` once, ends the
SITL by its PID and writes the record as JSON: a header (the autopilot's version, the date,
the command line) and the script's findings, every time in simulated seconds. The way to run
ArduPilot's SITL is that of shared/ardupilot/README.md and ArduPilot's Tools/autotest.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import os
import random
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rover_iba.world import load_world
from sitl.autopilot import BootTimes
from sitl.ports import bindable, free_udp_port
from sitl.rigs.fidelity_script import open_wire, run_script
from sitl.rigs.lockstep import lockstep_wire
from sitl.rigs.processes import end_all

HOME = "-35.363261,149.165230,584,0"
EXTRA_PARAMS = "PRX1_TYPE 2\n"        # proximity from MAVLink: the script is the lidar
BUNDLED_PARAMS = {"PRX1_TYPE": 2.0}
# x10 on this 2-core machine while other engineers' jobs ran (load average 4-8): 6-7 pauses of
# 0.4-3.1 s simulated in the 10 Hz lidar feed (the client descheduled), enough to time
# ArduPilot's proximity out; x4: at most one of 0.44 s. What is recorded is simulated time
# either way; the speedup only decides whether the client keeps up.
DEFAULT_SPEEDUP = 4.0
ROOT = Path(__file__).resolve().parents[2]
BUNDLED_WORLD = ROOT / "configs" / "worlds" / "empty.toml"


def _udp_port_free(port: int) -> bool:
    return bindable(port, socket.SOCK_DGRAM) and bindable(port, socket.SOCK_STREAM)


def pick_instance(rng: random.Random) -> int:
    """An instance number whose ports (5760+10N .. 5763+10N TCP, 5501+10N UDP ...) are free."""
    for _ in range(50):
        n = rng.randint(20, 90)
        if all(_udp_port_free(p + 10 * n) for p in (5760, 5761, 5762, 5763, 5501, 5502, 5503)):
            return n
    raise RuntimeError("no free ArduPilot SITL instance number in 20..90")


def _end(proc: subprocess.Popen[bytes]) -> None:
    end_all([proc])


def default_files(binary: Path) -> list[Path]:
    """The defaults for ``--model rover-skid``: $ARDUPILOT_ROVER_DEFAULTS (comma-separated) or
    rover.parm beside the binary, and rover-skid.parm beside that file when it is not named.

    Without rover-skid.parm ArduPilot's skid model runs on the car's servo functions and spins
    (measured: -4.0 rad/s under a 0.3 rad/s target), so the skid file is never left out.
    """
    env = os.environ.get("ARDUPILOT_ROVER_DEFAULTS", "")
    files = [Path(p) for p in env.split(",") if p] or [binary.parent / "rover.parm"]
    if not any(f.name == "rover-skid.parm" for f in files):
        skid = files[0].with_name("rover-skid.parm")
        if not skid.is_file():
            raise FileNotFoundError(f"rover-skid.parm not found beside {files[0]} (the skid model needs it)")
        files.append(skid)
    return files


@contextlib.contextmanager
def _scratch(keep: Path | None) -> Iterator[Path]:
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
        yield keep
        return
    path = Path(tempfile.mkdtemp(prefix="ardurover-"))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def record_genuine(binary: Path, defaults: list[Path], speedup: float = DEFAULT_SPEEDUP, seed: int | None = None,
                   workdir: Path | None = None) -> dict[str, Any]:
    """Run the script against ArduPilot's SITL and return the record (with its header)."""
    rng = random.Random(seed)
    wire, port_a, port_b = open_wire()
    with _scratch(workdir) as scratch:
        extra = scratch / "fidelity-extra.parm"
        extra.write_text(EXTRA_PARAMS)
        instance = pick_instance(rng)
        cmd = [str(binary), "--model", "rover-skid", "--speedup", f"{speedup:g}", "--home", HOME,
               "--defaults", ",".join(str(p) for p in [*defaults, extra]), "-I", str(instance),
               "--serial0", f"udpclient:127.0.0.1:{port_a}", "--serial1", f"udpclient:127.0.0.1:{port_b}",
               "--serial2", "none", "--rc-in-port", str(free_udp_port())]
        with open(scratch / "ardurover.log", "wb") as log:
            proc = subprocess.Popen(cmd, cwd=scratch, stdout=log, stderr=subprocess.STDOUT)
        try:
            body = run_script(wire)
        finally:
            _end(proc)
            wire.close()
    shown = [Path(cmd[0]).name, *(c.replace(str(scratch), "<scratch>") for c in cmd[1:])]
    header = _header("genuine ArduRover SITL", shown, speedup, body)
    header["extra_defaults"] = EXTRA_PARAMS.strip()
    return {"header": header, **body}


def record_bundled(params: dict[str, float] | None = None) -> dict[str, Any]:
    """Run the script against the bundled SITL in this process, stepped by the script
    (sitl/rigs/lockstep.py): the same world, parameters and boot times as the process below."""
    world = load_world(BUNDLED_WORLD)
    wire, _ = lockstep_wire(world, {**BUNDLED_PARAMS, **(params or {})}, BootTimes.like_ardupilot())
    body = run_script(wire)
    shown = ["(in process, lock-step)", "--world", str(BUNDLED_WORLD.relative_to(ROOT)), "--boot", "ardupilot",
             *[f"--param {k}={v:g}" for k, v in {**BUNDLED_PARAMS, **(params or {})}.items()]]
    return {"header": _header("bundled SITL, in process", shown, 0.0, body), **body}


def record_bundled_process(speedup: float = 10.0) -> dict[str, Any]:
    """Run the script against ``rover-iba-sitl`` as a process of its own, two UDP outputs."""
    wire, port_a, port_b = open_wire()
    cmd = [sys.executable, "-m", "sitl.cli", "--world", str(BUNDLED_WORLD), "--no-tcp", "--boot", "ardupilot",
           "--speedup", f"{speedup:g}", *[f"--param={k}={v:g}" for k, v in BUNDLED_PARAMS.items()],
           "--out", f"udp:127.0.0.1:{port_a}", "--out", f"udp:127.0.0.1:{port_b}"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        body = run_script(wire)
    finally:
        _end(proc)
        wire.close()
    shown = ["rover-iba-sitl", *cmd[3:]]
    return {"header": _header("bundled SITL (rover-iba-sitl process)", shown, speedup, body), **body}


def _header(what: str, command: list[str], speedup: float, body: dict[str, Any]) -> dict[str, Any]:
    banner = next((t["text"] for t in body.get("boot", {}).get("statustexts", [])
                   if t["text"].startswith("ArduRover V")), None)
    ver = body.get("autopilot_version", {})
    kind = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc"}.get(ver.get("type", 255), "")
    return {
        "what": what,
        "autopilot_version": f"{ver.get('flight_sw_version')}{kind} ({ver.get('flight_custom_version')})",
        "banner": banner,
        "recorded_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": command,
        "speedup": speedup,
        "script": "sitl/rigs/fidelity_script.py",
        "times": "simulated seconds, from the autopilot's time_boot_ms (clock resolution 0.05 s)",
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.rigs.record_ardupilot", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="where to write the JSON record")
    p.add_argument("--sitl", type=Path, default=None, help="ardurover binary (default: $ARDUPILOT_ROVER_SITL)")
    p.add_argument("--bundled", action="store_true", help="record the bundled SITL instead (in this process)")
    p.add_argument("--bundled-process", action="store_true",
                   help="record the bundled SITL as a process (rover-iba-sitl, UDP, paced by the wall clock)")
    p.add_argument("--speedup", type=float, default=DEFAULT_SPEEDUP,
                   help=f"simulated seconds per wall second (default {DEFAULT_SPEEDUP:g})")
    p.add_argument("--seed", type=int, default=None, help="seed for the instance number")
    p.add_argument("--keep", type=Path, default=None, help="keep ArduPilot's scratch directory here")
    p.add_argument("--tries", type=int, default=3, help="record again, up to this often, while the feed paused")
    args = p.parse_args(argv)
    if args.bundled:
        record = record_bundled()
    elif args.bundled_process:
        record = record_bundled_process(args.speedup)
    else:
        binary = args.sitl or (Path(os.environ["ARDUPILOT_ROVER_SITL"]) if os.environ.get("ARDUPILOT_ROVER_SITL")
                               else None)
        if binary is None or not binary.exists():
            p.error("no ArduRover SITL: give --sitl or set ARDUPILOT_ROVER_SITL")
        for attempt in range(1, args.tries + 1):
            record = record_genuine(binary, default_files(binary), args.speedup, args.seed, args.keep)
            if record["feed"]["steady"] or attempt == args.tries:
                break
            print(f"record_ardupilot: attempt {attempt}: the lidar feed paused for {record['feed']['max_gap_s']} s "
                  "simulated (the client was stalled); recording again", file=sys.stderr)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    print(f"record_ardupilot: {args.out} ({record['header']['what']}, {record['end_s']} s simulated)")
    if not record["feed"]["steady"]:
        print(f"record_ardupilot: warning: the lidar feed paused for {record['feed']['max_gap_s']} s simulated "
              "(the client was stalled); proximity figures may show ArduPilot's timeouts, not its steady state",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
