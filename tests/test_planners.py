"""Layer 1 and 2: IBA on every public world with both layouts, the other planners on every world
(one family per world in make test, a second beyond its budget in make test-rest;
ROVER_IBA_FULL_SUITE=1 runs all three, unmarked), and properties on generated worlds."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rover_iba.bench.gaps import narrowest_gap_m
from rover_iba.bench.optimal import is_reachable
from rover_iba.bench.report import CLEARANCE_TARGET_M
from rover_iba.bench.runner import run_episode
from rover_iba.config import RoverConfig
from rover_iba.planners import PLANNER_NAMES
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import PolygonObstacle, World, load_worlds

from .conftest import WORLDS

SUITE = load_worlds(WORLDS)
# Measured limits, each explained in docs/benchmarks.md. Strict: a fix shows up as XPASS.
KNOWN_MISSES: dict[tuple[str, str], str] = {
    ("narrow-doorway", "ardupilot8"): "45-degree sectors never show the 1 m doorway open (docs/planners.md)",
}
# Outcomes that flip when the start moves by a millimetre (measured from six starts: the world's
# and five nudged by 1 mm or 0.5 mrad; docs/benchmarks.md "Start sensitivity"), so they also flip
# with the last bits of numpy's vector sin/cos, which differ between CPUs (AVX2 here, AVX-512 on
# the CI machine of an earlier day: rooms timed out there and is reached here). Each runs, must
# never touch, must end in one of the outcomes measured and, reached, within the path measured
# plus a quarter; another outcome than the truth is an xfail that says what this run did.


@dataclass(frozen=True)
class Sensitive:
    why: str
    outcomes: frozenset[str]
    max_path_m: float


START_SENSITIVE: dict[tuple[str, str], Sensitive] = {
    ("rooms", "ardupilot8"): Sensitive(
        "reached from 4 of 6 starts 1 mm apart (100.5-101.3 m), a timeout at 221.8 m and a false "
        "'unreachable' at 102.3 m from the others (docs/planners.md)",
        # every outcome but a collision was measured: the path cap and no contact are what bind
        frozenset({"reached", "timeout", "unreachable"}), 1.25 * 101.3),
}


def _worlds_for(sensors: str) -> list[object]:
    """Every world. With the 8 sectors make test takes every other world (and every known miss
    and start-sensitive case); the rest are beyond its budget (make test-rest, .ci/run)."""
    params: list[object] = []
    for j, w in enumerate(SUITE):
        miss = KNOWN_MISSES.get((w.name, sensors))
        marks = [pytest.mark.xfail(strict=True, reason=miss)] if miss else []
        if sensors == "ardupilot8" and j % 2 and not miss and (w.name, sensors) not in START_SENSITIVE:
            marks.append(pytest.mark.beyond_budget)
        params.append(pytest.param(w, id=w.name, marks=marks))
    return params


# Issue 11's clearance target: at least CLEARANCE_TARGET_M from everything on every world whose
# narrowest gap the body fits is 2 x (radius + that) wide. The worlds measured short of it, with
# a floor a little under what was measured (this machine, 2026-12-24: rooms 0.162 m with the lidar,
# at its 1.4-1.5 m doors, no wider than the follow corridor; 0.188 m with the 8 sectors, whose
# spread returns the tip and pass rules leave alone: docs/planners.md "Corners at the follow margin").
# spiral with the 8 sectors: 0.183 m at the innermost wall's tip (x -0.15 m), rounding it into
# the goal's chamber; measured in a fresh venv on 2026-12-25 (numpy 2.4.6, scipy 1.17.1) at
# af19561 and at every later commit, though CI had passed it at af19561: the same spread-return case.
CLEARANCE_SHORT: dict[tuple[str, str], float] = {("rooms", "lidar72"): 0.15, ("rooms", "ardupilot8"): 0.15,
                                                 ("spiral", "ardupilot8"): 0.15}


def _check_iba(world: World, config: RoverConfig, sensors: str) -> None:
    result = run_episode(world, "iba", config, record=False)
    assert result.outcome != "collision", result.note
    assert result.min_clearance_m > 0.0
    radius = config.vehicle.radius_m
    if narrowest_gap_m(world, 2.0 * radius) >= 2.0 * (radius + CLEARANCE_TARGET_M):
        floor = CLEARANCE_SHORT.get((world.name, sensors), CLEARANCE_TARGET_M)
        assert result.min_clearance_m >= floor, (result.min_clearance_m, floor)
    expected = "unreachable" if world.reachable is False else "reached"
    sensitive = START_SENSITIVE.get((world.name, sensors))
    if sensitive is not None:
        assert result.outcome in sensitive.outcomes, (result.outcome, result.note)
        if result.outcome == "reached":
            assert result.path_length_m <= sensitive.max_path_m, result.path_length_m
        if result.outcome != expected:
            pytest.xfail(f"{sensitive.why}; this run: {result.outcome} after {result.path_length_m:.1f} m")
    assert result.outcome == expected, result.note


@pytest.mark.slow
@pytest.mark.parametrize("world", _worlds_for("lidar72"))
def test_suite_iba_lidar72(world: World, lidar_config: RoverConfig) -> None:
    _check_iba(world, lidar_config, "lidar72")


@pytest.mark.slow
@pytest.mark.parametrize("world", _worlds_for("ardupilot8"))
def test_suite_iba_ardupilot8(world: World, ardupilot8_config: RoverConfig) -> None:
    _check_iba(world, ardupilot8_config, "ardupilot8")


# The other planners' safety, two of the three families on every world (bug1 or bug2, distbug or
# tangentbug, iba-nomem or iba-paper), taking turns from world to world, so every planner drives
# a third of the suite and every pair of families meets on some world. make test runs one of the
# two a world (each planner on a sixth of the suite), the other is beyond its budget (make
# test-rest, and .ci/run after make test). The whole matrix (every planner on every world) was
# 42 % of the unit layer's time; it runs with ROVER_IBA_FULL_SUITE=1 (all 126 cases, in make test
# too), and make bench reports the
# collisions of all of it (docs/benchmarks.md).
OTHERS = ("bug1", "distbug", "iba-nomem", "bug2", "tangentbug", "iba-paper")   # family = index % 3
FULL_SUITE = os.environ.get("ROVER_IBA_FULL_SUITE") == "1"


def _other_cases() -> list[object]:
    assert set(OTHERS) == {p for p in PLANNER_NAMES if p not in ("iba", "distbug-paper")}
    cases: list[object] = []
    for j, w in enumerate(SUITE):
        for i, a in enumerate(OTHERS):
            if i == j % 6 or FULL_SUITE:
                cases.append(pytest.param(w, a, id=f"{w.name}-{a}"))
            elif i == (j + 2) % 6:
                cases.append(pytest.param(w, a, id=f"{w.name}-{a}", marks=pytest.mark.beyond_budget))
    return cases


@pytest.mark.slow
@pytest.mark.parametrize(("world", "algorithm"), _other_cases())
def test_suite_other_planners_never_touch(world: World, algorithm: str, lidar_config: RoverConfig) -> None:
    """Their outcomes are measured in docs/benchmarks.md; what is required is safety."""
    result = run_episode(world, algorithm, lidar_config, record=False)
    assert result.outcome != "collision", result.note
    assert result.min_clearance_m > 0.0


@pytest.mark.slow
def test_iba_with_noise_and_dropouts(lidar_config: RoverConfig) -> None:
    noisy = RoverConfig(lidar_config.vehicle, lidar_config.sensors.with_noise(0.02, 0.02),
                        lidar_config.planner, lidar_config.source)
    for world in SUITE:
        if world.name not in ("paper", "u-trap", "clutter", "goal-enclosed"):
            continue
        result = run_episode(world, "iba", noisy, seed=7, record=False)
        assert result.outcome != "collision"
        assert result.outcome == ("unreachable" if world.reachable is False else "reached")


def test_episode_is_deterministic(lidar_config: RoverConfig) -> None:
    world = next(w for w in SUITE if w.name == "paper")
    a = run_episode(world, "iba", lidar_config, seed=3)
    b = run_episode(world, "iba", lidar_config, seed=3)
    assert a.path_length_m == b.path_length_m and a.trajectory == b.trajectory


# ---------------------------------------------------------------------------- properties

def _box(cx: float, cy: float, hx: float, hy: float) -> PolygonObstacle:
    return PolygonObstacle(((cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy),
                            (cx - hx, cy + hy)))


@st.composite
def random_worlds(draw: st.DrawFn) -> World:
    """A start, a goal 12-25 m away and 1-4 boxes between them, kept clear of both ends."""
    dist = draw(st.floats(12.0, 25.0))
    obstacles = []
    for _ in range(draw(st.integers(1, 4))):
        cx = draw(st.floats(3.5, dist - 3.5))
        cy = draw(st.floats(-4.0, 4.0))
        hx = draw(st.floats(0.3, 2.0))
        hy = draw(st.floats(0.5, 5.0))
        obstacles.append(_box(cx, cy, hx, hy))
    return World(name="prop", start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(dist, 0.0),
                 obstacles=tuple(obstacles))


def _perimeter_grown(ob: PolygonObstacle, grow_m: float) -> float:
    return ob.perimeter_m + math.tau * grow_m


def _m_line_crossings(world: World, ob: PolygonObstacle) -> int:
    xs = np.linspace(world.start.x_m, world.goal.x_m, 2000)
    pts = np.array(ob.points)
    inside = (xs >= pts[:, 0].min()) & (xs <= pts[:, 0].max()) & (pts[:, 1].min() <= 0 <= pts[:, 1].max())
    return int(np.count_nonzero(np.diff(inside.astype(int)) == 1)) + int(inside[0])


PROPERTY_SETTINGS = settings(max_examples=12, deadline=None,
                             suppress_health_check=[HealthCheck.too_slow], derandomize=True)


@pytest.mark.slow
@PROPERTY_SETTINGS
@given(world=random_worlds())
def test_property_iba_terminates_correctly_without_touching(world: World,
                                                            lidar_config: RoverConfig) -> None:
    if world.solids.clearance(0.0, 0.0) < 0.8 or world.solids.clearance(world.goal.x_m, 0.0) < 0.8:
        return
    reachable = is_reachable(world, lidar_config.vehicle.radius_m)
    result = run_episode(world, "iba", lidar_config, record=False)
    assert result.outcome != "collision"
    assert result.min_clearance_m > 0.0
    assert result.outcome == ("reached" if reachable else "unreachable"), result.note


@pytest.mark.slow
@pytest.mark.beyond_budget   # 20-31 s of make test's unit layer; make test-rest and .ci/run run it
@PROPERTY_SETTINGS
@given(world=random_worlds())
def test_property_bug1_and_bug2_length_bounds(world: World, lidar_config: RoverConfig) -> None:
    """Lumelsky & Stepanov's bounds, perimeters taken on the path the follower keeps."""
    if world.solids.clearance(0.0, 0.0) < 0.8 or world.solids.clearance(world.goal.x_m, 0.0) < 0.8:
        return
    grow = lidar_config.vehicle.radius_m + lidar_config.planner.follow_margin_m
    obstacles = [o for o in world.obstacles if isinstance(o, PolygonObstacle)]
    d = world.straight_line_m
    slack = 3.0  # meeting 1 m early and settling onto the boundary
    bug1 = run_episode(world, "bug1", lidar_config, record=False)
    assert bug1.outcome != "collision"
    if bug1.outcome == "reached":
        bound1 = d + 1.5 * sum(_perimeter_grown(o, grow) for o in obstacles)
        assert bug1.path_length_m <= bound1 + slack * len(obstacles)
    bug2 = run_episode(world, "bug2", lidar_config, record=False)
    assert bug2.outcome != "collision"
    if bug2.outcome == "reached":
        bound = d + 0.5 * sum(max(1, _m_line_crossings(world, o)) * _perimeter_grown(o, grow)
                              for o in obstacles)
        assert bug2.path_length_m <= bound + slack * len(obstacles)
