"""The car benchmark's Reeds-Shepp reference (rover_iba/bench/car_reference.py, OMPL's RRT*).

Skipped with a one-line reason where the optional ``car`` extra (the ``ompl`` package) is absent.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from rover_iba.bench.car_reference import car_reference, ompl_available, reference_markdown
from rover_iba.config import load_rover_config
from rover_iba.world import load_world
from tests.conftest import CAR_TOML, ROVER_TOML

needs_ompl = pytest.mark.skipif(not ompl_available(), reason="the car extra (ompl) is not installed")

CAR = load_rover_config(CAR_TOML).vehicle
# OMPL's limit is wall-clock: 2 s found no way round the wall once while CI's other worker held
# a core (2026-12-17), so a search with nothing yet goes on for up to this much more
UNTIL_FOUND_S = 60.0


def world(tmp_path: Path, goal: tuple[float, float], wall: str = "") -> Path:
    path = tmp_path / "w.toml"
    path.write_text(f"""name = "ref"
reachable = true
[start]
x_m = 0.0
y_m = 0.0
yaw_deg = 0.0
[goal]
x_m = {goal[0]}
y_m = {goal[1]}
[boundary]
points = [[-8.0, -8.0], [8.0, -8.0], [8.0, 8.0], [-8.0, 8.0]]
{wall}
""")
    return path


@needs_ompl
def test_a_goal_behind_the_car_is_reached_by_reversing_not_by_a_loop(tmp_path: Path) -> None:
    ref = car_reference(load_world(world(tmp_path, (-3.0, 0.0))), CAR, budget_s=2.0, until_found_s=UNTIL_FOUND_S)
    # straight back is 3 m less the goal tolerance; driving forward, the car must turn half a
    # circle of radius 0.9 m (2.8 m) and come back 3 m besides, more than 5 m in all
    assert ref.length_m is not None and 2.6 <= ref.length_m < 5.0


@needs_ompl
def test_a_wall_in_the_way_makes_the_reference_longer_than_the_straight_line(tmp_path: Path) -> None:
    wall = "[[obstacles]]\nkind = \"polygon\"\npoints = [[2.0, -3.0], [2.5, -3.0], [2.5, 3.0], [2.0, 3.0]]\n"
    ref = car_reference(load_world(world(tmp_path, (5.0, 0.0), wall)), CAR, budget_s=2.0, until_found_s=UNTIL_FOUND_S)
    # round the wall's end at 3 m with the car's half width: at least 2 * hypot(2.5, 3.2) - 0.3
    assert ref.length_m is not None and ref.length_m > 7.5


@needs_ompl
def test_a_disc_rover_has_no_car_reference(tmp_path: Path) -> None:
    disc = load_rover_config(ROVER_TOML).vehicle
    with pytest.raises(ValueError, match="needs a car"):
        car_reference(load_world(world(tmp_path, (3.0, 0.0))), disc, budget_s=0.1)


def test_the_markdown_gives_both_ratios_and_names_misses() -> None:
    def run(world: str, outcome: str, length: float) -> dict[str, object]:
        return {"world": world, "sensors": "lidar72", "algorithm": "iba", "reachable": True,
                "outcome": outcome, "path_length_m": length, "optimal_length_m": 20.0}
    results = {"runs": [run("a", "reached", 25.0), run("b", "timeout", 90.0),
                        {**run("c", "unreachable", 5.0), "reachable": False}]}
    md = reference_markdown(results, [{"world": "a", "length_m": 24.0, "budget_s": 10.0},
                                      {"world": "b", "length_m": None, "budget_s": 10.0}])
    rows = {line.split(" | ")[0].lstrip("| "): line for line in md.splitlines() if line.startswith("| ")}
    assert rows["a"] == "| a | lidar72 | 20.0 | 24.0 | 25.0 | 1.25 | 1.04 |"
    assert rows["b"] == "| b | lidar72 | 20.0 | – | timeout | – | – |"
    assert "c" not in rows and "in 10 s per world" in md
    assert md.rstrip().endswith(": b (iba, lidar72: timeout).")
