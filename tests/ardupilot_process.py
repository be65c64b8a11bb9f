"""The genuine ArduRover SITL for the tests: skip where it is absent, and a run of the service on it.

``ARDUPILOT_ROVER_SITL`` / ``ARDUPILOT_ROVER_DEFAULTS`` name the binary and its rover.parm
(``.ci/run`` points them at ../shared/ardupilot/); without them every test using
:data:`need_ardupilot` is skipped with a one-line reason. Everything runs on loopback, each
ArduPilot in its own scratch directory and ``-I`` instance, ended by its PID
(``sitl/rigs/ardupilot.py``).
"""

from __future__ import annotations

import csv
import json
import subprocess
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from rover_iba.world import World, load_world
from sitl.rigs.ardupilot import ArduPilotBuild, ArduPilotProcess, find_ardupilot, start_ardupilot
from tests.sitl_process import ServiceProcess, start_service
from tests.timing import speedup_for

ROOT = Path(__file__).resolve().parent.parent
WORLDS = ROOT / "configs" / "worlds"
BUILD, WHY_NOT = find_ardupilot()
need_ardupilot = pytest.mark.skipif(BUILD is None, reason=f"genuine ArduPilot SITL: {WHY_NOT}")
NOMINAL_SPEEDUP = 10.0   # on an idle machine; tests.timing scales it by the CPU share available
GENUINE_COST_PER_X = 0.095  # cores per x1 for ardurover + attached sensors + service, measured here
                            # (ps, 2026-12-16, goal-enclosed and clutter with lidar72 at x9.7-x10): the
                            # service 7-8, the attachment 5-6, ardurover 3 CPU-s in 16-18 s wall
# What the service's rover needs of ArduPilot beyond the defaults (docs/ardupilot.md): GUIDED
# speed capped at the vehicle's (WP_SPEED; CRUISE_* left as calibrated), and ArduPilot's own
# simple avoidance off: on by default as soon as a proximity sensor exists (AVOID_ENABLE 3, a 2 m
# AVOID_MARGIN) it stops the rover 2 m from every wall the follower keeps 0.45 m from.
ROVER_PARAMS: dict[str, float] = {"WP_SPEED": 0.44, "AVOID_ENABLE": 0}


def ekf_goal(world: World) -> str:
    """The world's goal in the SITL's local frame (its EKF origin is where the rover starts)."""
    return f"{world.goal.x_m - world.start.x_m:.3f},{world.goal.y_m - world.start.y_m:.3f}"


@dataclass
class GenuineRun:
    world: str
    sensors: str
    code: int | None = None
    service_log: str = ""
    stats: dict[str, Any] = field(default_factory=dict)
    attach: dict[str, Any] = field(default_factory=dict)
    collided_rows: int = 0
    contacts: str = ""
    wall_s: float = 0.0
    ardupilot_log: str = ""
    speedup: float = 0.0

    def why(self) -> str:
        return (f"{self.world}/{self.sensors}: exit {self.code}, speed-up x{self.speedup:g}, attach {self.attach}\n"
                f"{self.contacts}\n"
                f"service log (end):\n{self.service_log[-2500:]}\nardupilot (end):\n{self.ardupilot_log[-600:]}")


def collided_rows(trajectory: Path) -> int:
    if not trajectory.exists():
        return 0
    return len(_contact_rows(trajectory))


def _contact_rows(trajectory: Path) -> list[dict[str, float]]:
    """The ground truth's samples in contact, parsed; a row cut short (the attach process ended
    mid-write) is not a sample and is left out."""
    rows = []
    with trajectory.open() as f:
        for r in csv.DictReader(f):
            try:
                row = {k: float(r[k]) for k in ("t_s", "x_m", "y_m", "speed_mps", "collided", "clearance_m")}
            except (TypeError, ValueError):
                continue
            if row["collided"] != 0.0:
                rows.append(row)
    return rows


def contact_summary(trajectory: Path) -> str:
    """Where and when the ground truth was in contact (first and deepest sample), for a failure
    message: simulated time, position, speed and clearance. Empty if it never was."""
    return _summarise_contacts(_contact_rows(trajectory)) if trajectory.exists() else ""


def _summarise_contacts(rows: list[dict[str, float]]) -> str:
    if not rows:
        return ""

    def line(r: dict[str, float]) -> str:
        return (f"t {r['t_s']:.1f} s at N{r['x_m']:.2f} E{r['y_m']:.2f}, "
                f"{r['speed_mps']:.2f} m/s, clearance {r['clearance_m']:.3f} m")
    deepest = min(rows, key=lambda r: r["clearance_m"])
    return f"contact: first {line(rows[0])}; deepest {line(deepest)}; last at t {rows[-1]['t_s']:.1f} s"


@contextmanager
def genuine(tmp_path: Path, world: str, sensors: Path, *, params: dict[str, float] | None = None,
            faults: Sequence[str] = (), signing_key: Path | None = None,
            speedup: float | None = None, model: str = "rover-skid",
            vehicle: Path | None = None, runs: int = 1) -> Iterator[ArduPilotProcess]:
    """ArduPilot's SITL at the world's start with the world attached; stopped on exit. The
    speed-up is what the machine can give now (tests/timing.py), for ``runs`` such rovers at
    once, unless one is asked for."""
    assert BUILD is not None
    speedup = speedup if speedup is not None else speedup_for(NOMINAL_SPEEDUP, runs=runs,
                                                              cost_per_x=GENUINE_COST_PER_X)
    work = tmp_path / f"ap-{world}-{sensors.stem}-{time.monotonic_ns()}"
    ap = start_ardupilot(BUILD, load_world(WORLDS / f"{world}.toml"), speedup=speedup,
                         params={**ROVER_PARAMS, **(params or {})}, workdir=work, sensors=sensors,
                         world_path=WORLDS / f"{world}.toml", trajectory=work / "truth.csv",
                         attach_stats=work / "attach.json", sensor_faults=tuple(faults), signing_key=signing_key,
                         model=model, vehicle=vehicle)
    try:
        yield ap
    finally:
        ap.stop()


def attach_stats(ap: ArduPilotProcess) -> dict[str, Any]:
    path = ap.workdir / "attach.json"
    return json.loads(path.read_text()) if path.exists() else {}


def drive(tmp_path: Path, world: str, sensors: Path, *args: str, timeout_s: float = 600.0,
          params: dict[str, float] | None = None, faults: Sequence[str] = (),
          speedup: float | None = None, model: str = "rover-skid", vehicle: Path | None = None,
          runs: int = 1) -> GenuineRun:
    """The service to the world's goal on a fresh genuine SITL, to the end. ``model`` "rover" is
    ArduPilot's car; ``vehicle`` the service's and the attached sensors' config (its body)."""
    run = GenuineRun(world, sensors.stem)
    t0 = time.monotonic()
    w = load_world(WORLDS / f"{world}.toml")
    with genuine(tmp_path, world, sensors, params=params, faults=faults, speedup=speedup, model=model,
                 vehicle=vehicle, runs=runs) as ap:
        run.speedup = ap.speedup
        stats = ap.workdir / "service.json"
        config = ("--config", str(vehicle)) if vehicle is not None else ()
        svc: ServiceProcess = start_service(tmp_path, f"udp:127.0.0.1:{ap.service_port}", "--goal", ekf_goal(w),
                                            "--arm", "--stats", str(stats), *config,
                                            *args, speedup=ap.speedup)
        try:
            run.code = svc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            run.code = None
        finally:
            svc.stop()
        run.service_log = svc.log()
        run.stats = json.loads(stats.read_text()) if stats.exists() else {}
        ap.stop()
        run.attach = attach_stats(ap)
        contacts = _contact_rows(ap.workdir / "truth.csv") if (ap.workdir / "truth.csv").exists() else []
        run.collided_rows, run.contacts = len(contacts), _summarise_contacts(contacts)
        run.ardupilot_log = ap.log()
    run.wall_s = time.monotonic() - t0
    return run


__all__ = ["BUILD", "GENUINE_COST_PER_X", "NOMINAL_SPEEDUP", "ROVER_PARAMS", "ArduPilotBuild", "GenuineRun",
           "attach_stats", "contact_summary", "drive", "ekf_goal", "genuine", "need_ardupilot"]
