"""A car (configs/rover-car.toml) end to end: the service driving the bundled SITL's car, and
ArduPilot's own SITL car (``--model rover``) through ``rover-iba-sitl --attach``.

The worlds are the ones a new user tried (the slalom arena where the skid-steer assumptions left
the car touching the first wall), a U trap and a cluttered world. Ground truth is the simulator's
trajectory (the attached sensors' SIMSTATE for ArduPilot), checked with the car's rectangle: any
overlap fails the test whatever the service reported. The genuine runs are skipped with a
one-line reason where ``ARDUPILOT_ROVER_SITL`` names no binary.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from rover_iba.bench.runner import run_episode
from rover_iba.config import load_rover_config
from rover_iba.world import load_world
from tests.ardupilot_process import GENUINE_COST_PER_X, drive, need_ardupilot
from tests.conftest import CAR_TOML, LIDAR72, WORLDS
from tests.known_misses import known_miss
from tests.sitl_process import free_udp_port, run_sitl, start_service
from tests.timing import speedup_for

pytestmark = pytest.mark.slow
# The bundled car drives u-trap here (the turn round at the trap's end); slalom and u-trap are
# driven by ArduPilot's own car below (its clutter run is a known miss). The bundled SITL is the
# tool, ArduPilot's car the target, and make test has 15 minutes on 2 cores: the bundled car's run
# and ArduPilot's car on slalom are beyond that budget (make test-rest, and .ci/run after make test).
CAR_WORLDS = (pytest.param("u-trap", marks=pytest.mark.beyond_budget),)
# clutter on ArduPilot's car failed in 1 of 2 runs (the other reached it, 56.6 m). The failure
# (ArduPilot 4.7 SITL at 9.3x, load 6): from 40.8 s sim
# the car drove straight at about 0.45 m/s into the first block (contact at 55.6 s, N6.3 E-0.2)
# while the service logged "stale ranges, stopped" / "stale pose, stopped" over and over and met
# the obstacle only at the contact; it then ended unreachable after 5 stalls at (25.7, -0.9).
# The bundled car reaches it. Why the stops did not slow the car is not yet found.
GENUINE_WORLDS = (pytest.param("slalom", marks=pytest.mark.beyond_budget), "u-trap",
                  pytest.param("clutter", marks=known_miss(
                      "ArduPilot's car drove into clutter's first block through stale-data stops in 1 of 2 runs "
                      "(measured; cause not found; passed in 3 e2e runs on 2026-12-16; docs/ardupilot.md)")))
PATH_TOLERANCE = 0.20     # the target: within 20 % of the offline car run
NOMINAL_SPEEDUP = 4.0     # u-trap alone at 2x on a machine loaded 7.7: reached, 51.3 m (offline 51.2 m)
# ArduPilot's car at x10 beside another e2e test touched u-trap's wall (26 samples, a fresh-clone CI
# run here, 2026-12-16) through "stale pose, stopped": a stop that arrives 0.1-0.3 s of wall time
# late is 0.4-1.3 m of simulated driving at x10. At x6 the same lateness is 0.3-0.8 m.
GENUINE_CAR_SPEEDUP = 6.0


def offline(world: str) -> tuple[str, float]:
    r = run_episode(load_world(WORLDS / f"{world}.toml"), "iba", load_rover_config(CAR_TOML, LIDAR72), record=False)
    return r.outcome, r.path_length_m


def drive_bundled_car(tmp_path: Path, world: str) -> tuple[int, Path, Path, str]:
    """One world on the bundled SITL's car, alone, at the speed-up the machine gives now: three
    pairs at once at 4.6x on a machine loaded 7-9 (other sessions' work) fell behind real time
    ("stale pose", "pose jumped") and touched walls in all three worlds (measured)."""
    speedup = speedup_for(NOMINAL_SPEEDUP)
    port = free_udp_port()
    traj, stats = tmp_path / f"{world}.csv", tmp_path / f"{world}.json"
    goal = load_world(WORLDS / f"{world}.toml").goal
    with run_sitl(tmp_path, "--out", f"udp:127.0.0.1:{port}", "--no-tcp", "--vehicle", str(CAR_TOML),
                  "--trajectory", str(traj), "--lidar-hz", "20", world=world, speedup=speedup):
        svc = start_service(tmp_path, f"udp:127.0.0.1:{port}", "--goal", f"{goal.x_m},{goal.y_m}", "--arm",
                            "--config", str(CAR_TOML), "--stats", str(stats), speedup=speedup)
        try:
            code = svc.wait(900)
        finally:
            svc.stop()
    return code, traj, stats, svc.log()


@pytest.mark.parametrize("world", CAR_WORLDS)
def test_the_service_drives_the_bundled_sitls_car_to_the_goal(tmp_path: Path, world: str) -> None:
    expected, length = offline(world)
    assert expected == "reached", f"offline the car does not reach {world}: {expected}"
    code, traj, stats, log = drive_bundled_car(tmp_path, world)
    touched = [r for r in csv.DictReader(traj.open()) if float(r["collided"]) != 0.0]
    assert code == 0 and not touched, f"{world}: exit {code}, {len(touched)} samples in contact\n{log[-1500:]}"
    path = json.loads(stats.read_text())["path_length_m"]
    assert abs(path - length) <= PATH_TOLERANCE * length, f"{world}: path {path:.1f} m vs offline {length:.1f} m"


@need_ardupilot
@pytest.mark.parametrize("world", GENUINE_WORLDS)
def test_the_service_drives_ardupilots_own_car_to_the_goal(tmp_path: Path, world: str) -> None:
    """ArduPilot's SITL with its default car model: reached, nothing touched, the path near offline."""
    expected, length = offline(world)
    assert expected == "reached", f"offline the car does not reach {world}: {expected}"
    run = drive(tmp_path, world, LIDAR72, model="rover", vehicle=CAR_TOML,
                speedup=speedup_for(GENUINE_CAR_SPEEDUP, cost_per_x=GENUINE_COST_PER_X))
    assert not run.collided_rows and run.attach.get("collisions", 1) == 0, \
        f"{run.collided_rows} ground-truth samples in contact\n{run.why()}"
    assert run.code == 0, run.why()
    path = run.stats["path_length_m"]
    assert abs(path - length) <= PATH_TOLERANCE * length, f"path {path:.1f} m vs offline {length:.1f} m\n{run.why()}"
