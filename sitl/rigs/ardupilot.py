"""ArduPilot's own Rover SITL as a process, for tests and benchmarks, with the world attached.

The binary and its defaults come from ``ARDUPILOT_ROVER_SITL`` (an ``ardurover`` built with
ArduPilot's ``./waf configure --board sitl && ./waf rover``) and ``ARDUPILOT_ROVER_DEFAULTS``
(its ``Tools/autotest/default_params/rover.parm``; ``rover-skid.parm`` is looked for beside it).
:func:`find_ardupilot` returns None, with the reason, where they are missing, so tests skip.

Every instance runs in its own scratch directory (ArduPilot writes eeprom.bin and logs/ into the
current directory) with its own ``-I`` instance and ports, and talks over loopback only: its
serial ports are ``udpclient:127.0.0.1:PORT`` links to ports we listen on, laid out as on a
rover: SERIAL0 (the USB port, channel 0) for a ground station, SERIAL1 (TELEM1) for the
companion service, SERIAL2 (TELEM2) for the attached sensors. So nothing of ours listens on
another interface. ArduPilot itself still binds its RC-input UDP port on every interface
(``--rc-in-port`` moves it to a free port; no data is sent there). It is ended by its PID.

Parameters a run needs beyond the defaults go into an extra defaults file (``--defaults
a.parm,b.parm``), the way ``sim_vehicle.py --add-param-file`` does it: ``PRX1_TYPE 2`` so the
attached sensors feed ArduPilot's proximity library, and for proximity layouts ``MAV3_OPTIONS 2``
(bit 1: no forwarding on SERIAL2's channel) so the service sees only ArduPilot's own 8 sectors,
as on a rover whose proximity sensor is wired to the flight controller.
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from rover_iba.config import RoverConfig, load_rover_config
from rover_iba.world import World
from sitl.attach import sitl_home
from sitl.autopilot import sensor_kind
from sitl.ports import free_udp_port
from sitl.rigs.processes import end_all

ROOT = Path(__file__).resolve().parents[2]
ENV_BINARY = "ARDUPILOT_ROVER_SITL"
ENV_DEFAULTS = "ARDUPILOT_ROVER_DEFAULTS"
MODELS = ("rover-skid", "rover")


@dataclass(frozen=True)
class ArduPilotBuild:
    binary: Path
    defaults: Path            # rover.parm
    skid_defaults: Path | None  # rover-skid.parm beside it, if present

    def defaults_for(self, model: str) -> list[Path]:
        if model == "rover-skid":
            if self.skid_defaults is None:
                raise FileNotFoundError(f"rover-skid.parm not found beside {self.defaults}")
            return [self.defaults, self.skid_defaults]
        return [self.defaults]


def find_ardupilot(env: Mapping[str, str] | None = None) -> tuple[ArduPilotBuild | None, str]:
    """The genuine SITL named by the environment, or (None, why not)."""
    env = os.environ if env is None else env
    binary = env.get(ENV_BINARY, "")
    if not binary:
        return None, f"{ENV_BINARY} is not set (a genuine ArduRover SITL binary; .ci/run sets it)"
    b = Path(binary)
    if not (b.is_file() and os.access(b, os.X_OK)):
        return None, f"{ENV_BINARY}={binary} is not an executable file"
    defaults = Path(env.get(ENV_DEFAULTS, "") or b.with_name("rover.parm"))
    if not defaults.is_file():
        return None, f"{ENV_DEFAULTS}={defaults} is not a file (rover.parm)"
    skid = defaults.with_name("rover-skid.parm")
    return ArduPilotBuild(b, defaults, skid if skid.is_file() else None), ""


def params_text(params: Mapping[str, float]) -> str:
    return "".join(f"{name} {value:g}\n" for name, value in params.items())


@dataclass
class ArduPilotProcess:
    proc: subprocess.Popen[bytes]
    workdir: Path
    gcs_port: int         # SERIAL0 sends here (udpclient): a ground station listens on udp:127.0.0.1:PORT
    service_port: int     # SERIAL1 sends here: the service listens on it
    sensor_port: int      # SERIAL2 sends here: the attached sensors listen on it
    speedup: float
    log_path: Path
    instance: int
    attach: subprocess.Popen[bytes] | None = None
    attach_log: Path | None = None
    extra: dict[str, str] = field(default_factory=dict)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self) -> None:
        end_all([p for p in (self.attach, self.proc) if p is not None], grace_s=10.0)


def _instance() -> int:
    """An -I instance number. With every serial port a udpclient, ArduPilot listens on none of
    the ports it derives from it (5760 + 10 I ...); only the scratch directory must differ."""
    return random.randint(10, 200)


def attach_params(config: RoverConfig) -> dict[str, float]:
    """What ArduPilot needs to take the attached sensors (see the module docstring)."""
    params: dict[str, float] = {"PRX1_TYPE": 2}
    if sensor_kind(config) != "lidar":
        params["MAV3_OPTIONS"] = 2
    return params


def start_ardupilot(build: ArduPilotBuild, world: World, *, model: str = "rover-skid", speedup: float = 10.0,
                    params: Mapping[str, float] | None = None, workdir: Path | None = None,
                    sensors: Path | None = None, vehicle: Path | None = None, sensor_faults: tuple[str, ...] = (),
                    trajectory: Path | None = None, attach_stats: Path | None = None,
                    lidar_hz: float = 10.0, world_path: Path | None = None,
                    signing_key: Path | None = None) -> ArduPilotProcess:
    """ArduPilot's SITL at the world's start, and (with ``world_path``) ``rover-iba-sitl
    --attach`` feeding it the world's ranges (``attach_params`` added to ``params``). Ends them
    with :meth:`ArduPilotProcess.stop`."""
    if model not in MODELS:
        raise ValueError(f"model {model!r}: expected one of {MODELS}")
    # ardurover runs in the work directory: every path handed to it must be absolute
    work = (workdir or Path(tempfile.mkdtemp(prefix="ardurover-"))).resolve()
    work.mkdir(parents=True, exist_ok=True)
    every: dict[str, float] = {}
    if world_path is not None:
        config = load_rover_config(vehicle or ROOT / "configs" / "rover.toml", sensors)
        every.update(attach_params(config))
    every.update(params or {})
    extra = work / "rover-iba.parm"
    extra.write_text(params_text(every), encoding="utf-8")
    defaults = [*build.defaults_for(model), extra]
    gcs_port, service_port, sensor_port, rc_port = free_udp_port(), free_udp_port(), free_udp_port(), free_udp_port()
    lat, lon, alt, heading = sitl_home(world)
    inst = _instance()
    log_path = work / "ardurover.log"
    cmd = [str(build.binary), "--model", model, "--speedup", f"{speedup:g}",
           "--home", f"{lat:.7f},{lon:.7f},{alt:g},{heading:g}", "--defaults", ",".join(map(str, defaults)),
           "-I", str(inst), "--serial0", f"udpclient:127.0.0.1:{gcs_port}",
           "--serial1", f"udpclient:127.0.0.1:{service_port}", "--serial2", f"udpclient:127.0.0.1:{sensor_port}",
           "--rc-in-port", str(rc_port)]
    attach_proc = None
    attach_log = None
    if world_path is not None:
        # the sensors listen first, so ArduPilot's first frames on SERIAL1 find them
        acmd = [sys.executable, "-m", "sitl.cli", "--world", str(world_path), "--attach",
                f"udp:127.0.0.1:{sensor_port}", "--lidar-hz", f"{lidar_hz:g}"]
        if vehicle is not None:
            acmd += ["--vehicle", str(vehicle)]
        if sensors is not None:
            acmd += ["--sensors", str(sensors)]
        for fault in sensor_faults:
            acmd += ["--sensor-fault", fault]
        if trajectory is not None:
            acmd += ["--trajectory", str(trajectory)]
        if attach_stats is not None:
            acmd += ["--stats", str(attach_stats)]
        if signing_key is not None:
            acmd += ["--signing-key", str(signing_key)]
        attach_log = work / "attach.log"
        with open(attach_log, "wb") as out:
            attach_proc = subprocess.Popen(acmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 30
        while "attached to" not in attach_log.read_text(errors="replace"):
            if attach_proc.poll() is not None or time.monotonic() > deadline:
                attach_proc.kill()
                raise RuntimeError(f"rover-iba-sitl --attach did not start: {attach_log.read_text()}")
            time.sleep(0.05)
    with open(log_path, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=work, stdout=out, stderr=subprocess.STDOUT)
    return ArduPilotProcess(proc, work, gcs_port, service_port, sensor_port, speedup, log_path, inst, attach_proc,
                            attach_log, {"cmd": " ".join(cmd)})


@contextmanager
def running_ardupilot(build: ArduPilotBuild, world: World, **kwargs: object) -> Iterator[ArduPilotProcess]:
    ap = start_ardupilot(build, world, **kwargs)  # type: ignore[arg-type]
    try:
        yield ap
    finally:
        ap.stop()
