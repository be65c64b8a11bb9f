"""PX4's own SITL (SIH, the Ackermann rover) as a process, for tests and benchmarks, with the
world attached.

``PX4_SITL`` names a folder laid out as ``../shared/px4/`` (``bin/px4``, ``etc/``,
``modules.txt`` and its ``run-sih-rover`` launcher: PX4's ``make px4_sitl`` build, airframe
10045 ``sihsim_rover_ackermann``; shared/px4/README.md). :func:`find_px4` returns None, with
the reason, where it is missing, so tests skip.

Every instance runs in its own working directory (PX4 writes parameters, dataman and logs
there) with its own ``-i`` instance (PX4 refuses a second server for an instance that runs:
another is tried) and talks over loopback ports chosen here, not PX4's fixed 14540 + i: PX4's
start-up script sources ``px4-rc.mavlink`` from the PATH ("user defined mavlink streams for
instances can be in PATH", ``etc/init.d-posix/rcS``), so a ``px4-rc.mavlink`` written into the
working directory and put first on the PATH replaces the stock links with three of ours, laid
out as on a rover:

* the onboard link (``-m onboard``) to the companion service: PX4 listens on
  ``px4_service_port`` and sends to ``service_port``, where the service listens;
* a ground station link (``-m normal``) on ``px4_gcs_port`` / ``gcs_port``;
* a sensor link (``-m custom``, no streams) on ``px4_sensor_port`` / ``sensor_port`` for
  ``rover-iba-sitl --attach``, which asks it for HIL_STATE_QUATERNION (the truth) and sends its
  ranges to ``service_port`` with ``--ranges-to``, as a lidar bridge behind mavlink-router.

The same script sets the parameters a run needs (:data:`ROVER_PARAMS`, then the caller's) after
everything else, so they win over the airframe's defaults and over the speed factor's scaling
of ``COM_OF_LOSS_T`` (rcS multiplies it by ``PX4_SIM_SPEED_FACTOR``). Home comes from
``PX4_HOME_LAT/LON/ALT`` (``px4-rc.sihsim``); SIH starts the rover facing north. PX4 also sends
its DDS client's datagrams to 127.0.0.1:8888 (nobody listens); nothing else leaves loopback.
Everything is ended by its PID.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from rover_iba.world import World
from sitl.attach import sitl_home
from sitl.ports import free_udp_port
from sitl.rigs.processes import end_all

ROOT = Path(__file__).resolve().parents[2]
ENV = "PX4_SITL"
INSTANCES = range(10, 200)
START_TIMEOUT_S = 60.0

# What the tests' rover needs of PX4 beyond the airframe's defaults, and why (docs/px4.md):
ROVER_PARAMS: dict[str, float] = {
    "COM_OF_LOSS_T": 1.0,      # PX4's default, which the speed factor would otherwise scale
    "RO_SPEED_P": 0.2,         # the airframe's 0.001 leaves the speed loop open: at 0.44 m/s the SIH rover
                               # never broke away from its static friction (measured)
    "RO_SPEED_I": 0.0,         # under zero-velocity setpoints the SIH rover crept 8.3 mm/s with 0.4,
                               # 9.5 with 0.1, 4.2 with 0 (its EKF, 30 s, x3); with 0 it still drove
                               # 0.43-0.48 m/s asked 0.44: docs/px4.md
    "RO_MAX_THR_SPEED": 2.6,   # the SIH rover's speed per unit throttle near 0.44 m/s (feed-forward)
    "RO_ACCEL_LIM": 1.0,       # gentle speed steps: no breakaway overshoot
    "RO_SPEED_LIM": 0.44,      # the vehicle's top speed (configs/rover.toml), as WP_SPEED on ArduPilot
}


@dataclass(frozen=True)
class Px4Build:
    root: Path   # bin/px4, etc/, modules.txt, run-sih-rover

    @property
    def launcher(self) -> Path:
        return self.root / "run-sih-rover"


def find_px4(env: Mapping[str, str] | None = None) -> tuple[Px4Build | None, str]:
    """The genuine PX4 SITL named by the environment, or (None, why not)."""
    env = os.environ if env is None else env
    where = env.get(ENV, "")
    if not where:
        return None, f"{ENV} is not set (a folder with PX4's SITL build and run-sih-rover; .ci/run sets it)"
    root = Path(where)
    if root.is_file():           # the binary itself: its folder's parent
        root = root.parent.parent
    build = Px4Build(root)
    for need in (root / "bin" / "px4", build.launcher):
        if not (need.is_file() and os.access(need, os.X_OK)):
            return None, f"{ENV}={where}: {need} is not an executable file"
    if not (root / "etc" / "init.d-posix" / "rcS").is_file():
        return None, f"{ENV}={where}: no etc/init.d-posix/rcS"
    return build, ""


@dataclass
class Px4Process:
    proc: subprocess.Popen[bytes]
    workdir: Path
    instance: int
    service_port: int        # the service listens here (PX4's onboard link sends here)
    px4_service_port: int    # PX4 listens here for the service
    gcs_port: int            # a ground station listens here
    px4_gcs_port: int
    sensor_port: int         # the attached sensors listen here
    px4_sensor_port: int
    speedup: float
    log_path: Path
    attach: subprocess.Popen[bytes] | None = None
    attach_log: Path | None = None
    extra: dict[str, str] = field(default_factory=dict)

    @property
    def system_id(self) -> int:
        return self.instance + 1     # rcS: MAV_SYS_ID = instance + 1

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self) -> None:
        end_all([p for p in (self.attach, self.proc) if p is not None], grace_s=15.0)


@dataclass(frozen=True)
class Ports:
    service: int
    px4_service: int
    gcs: int
    px4_gcs: int
    sensor: int
    px4_sensor: int

    @classmethod
    def free(cls) -> Ports:
        return cls(*(free_udp_port() for _ in range(6)))


def links_script(ports: Ports, params: Mapping[str, float]) -> str:
    """The ``px4-rc.mavlink`` that replaces PX4's stock links (see the module docstring)."""
    lines = ["#!/bin/sh", "# rover-iba (sitl/rigs/px4.py): this instance's links on loopback ports chosen for it",
             f"mavlink start -x -u {ports.px4_service} -r 4000000 -f -m onboard -o {ports.service}",
             f"mavlink start -x -u {ports.px4_gcs} -r 4000000 -f -o {ports.gcs}",
             f"mavlink start -x -u {ports.px4_sensor} -r 400000 -m custom -o {ports.sensor}"]
    lines += [f"param set {name} {value:g}" for name, value in params.items()]
    return "\n".join(lines) + "\n"


def attach_command(world_path: Path, ports: Ports, lidar_hz: float, vehicle: Path | None, sensors: Path | None,
                   trajectory: Path | None, attach_stats: Path | None, sensor_faults: tuple[str, ...]) -> list[str]:
    cmd = [sys.executable, "-m", "sitl.cli", "--world", str(world_path), "--attach", f"udp:127.0.0.1:{ports.sensor}",
           "--ranges-to", f"udp:127.0.0.1:{ports.service}", "--lidar-hz", f"{lidar_hz:g}"]
    for flag, value in (("--vehicle", vehicle), ("--sensors", sensors), ("--trajectory", trajectory),
                        ("--stats", attach_stats)):
        if value is not None:
            cmd += [flag, str(value)]
    for fault in sensor_faults:
        cmd += ["--sensor-fault", fault]
    return cmd


def start_px4(build: Px4Build, world: World, *, speedup: float = 1.0, params: Mapping[str, float] | None = None,
              workdir: Path | None = None, sensors: Path | None = None, vehicle: Path | None = None,
              sensor_faults: tuple[str, ...] = (), trajectory: Path | None = None,
              attach_stats: Path | None = None, lidar_hz: float = 10.0,
              world_path: Path | None = None) -> Px4Process:
    """PX4's SIH rover at the world's start and, with ``world_path``, ``rover-iba-sitl --attach``
    feeding the world's ranges to the service's port. Ends them with :meth:`Px4Process.stop`."""
    if abs(world.start.yaw_rad) > 1e-6:
        raise ValueError(f"world {world.name}: PX4's SIH starts the rover facing north; the world starts "
                         f"at {world.start.yaw_rad:.2f} rad")
    work = (workdir or Path(tempfile.mkdtemp(prefix="px4-"))).resolve()   # PX4 runs in it too
    work.mkdir(parents=True, exist_ok=True)
    lat, lon, alt, _ = sitl_home(world)
    every = {**ROVER_PARAMS, **(params or {})}
    for _attempt in range(5):
        ports, instance = Ports.free(), random.choice(INSTANCES)
        rc = work / "rc"
        rc.mkdir(exist_ok=True)
        (rc / "px4-rc.mavlink").write_text(links_script(ports, every), encoding="utf-8")
        env = {**os.environ, "PATH": f"{rc}{os.pathsep}{os.environ.get('PATH', '')}",
               "PX4_HOME_LAT": f"{lat:.7f}", "PX4_HOME_LON": f"{lon:.7f}", "PX4_HOME_ALT": f"{alt:g}"}
        if speedup != 1.0:
            env["PX4_SIM_SPEED_FACTOR"] = f"{speedup:g}"
        attach = attach_log = None
        if world_path is not None:   # the sensors listen first, so PX4's first frames find them
            attach_log = work / "attach.log"
            with open(attach_log, "wb") as out:
                attach = subprocess.Popen(attach_command(world_path, ports, lidar_hz, vehicle, sensors, trajectory,
                                                         attach_stats, sensor_faults),
                                          cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
            _wait_for(attach_log, "attached to", attach, 30.0, "rover-iba-sitl --attach")
        log_path = work / f"px4-{instance}.log"
        with open(log_path, "wb") as out:
            proc = subprocess.Popen([str(build.launcher), str(work / "px4"), str(instance)], cwd=work, env=env,
                                    stdout=out, stderr=subprocess.STDOUT)
        px4 = Px4Process(proc, work, instance, ports.service, ports.px4_service, ports.gcs, ports.px4_gcs,
                         ports.sensor, ports.px4_sensor, speedup, log_path, attach, attach_log,
                         {"params": ", ".join(f"{k} {v:g}" for k, v in every.items())})
        try:
            seen = _wait_for(log_path, "Startup script returned", proc, START_TIMEOUT_S, "PX4",
                             give_up_on="already running")
        except RuntimeError:
            px4.stop()
            raise
        if "already running" not in seen:
            return px4
        px4.stop()      # that instance number is taken: another, with fresh ports
    raise RuntimeError("PX4: no free instance number after 5 tries")


def _wait_for(log: Path, text: str, proc: subprocess.Popen[bytes], timeout_s: float, what: str,
              give_up_on: str | None = None) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        seen = log.read_text(errors="replace") if log.exists() else ""
        if text in seen or (give_up_on is not None and give_up_on in seen):
            return seen
        if proc.poll() is not None or time.monotonic() > deadline:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(5)
            raise RuntimeError(f"{what} did not start: {seen[-2000:]}")
        time.sleep(0.05)


@contextmanager
def running_px4(build: Px4Build, world: World, **kwargs: object) -> Iterator[Px4Process]:
    px4 = start_px4(build, world, **kwargs)  # type: ignore[arg-type]
    try:
        yield px4
    finally:
        px4.stop()
