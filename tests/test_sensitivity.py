"""rover_iba.bench.sensitivity: the start-nudge and heading-error tables; run_episode's heading error."""

from __future__ import annotations

import math
from pathlib import Path

from rover_iba.bench.runner import run_episode
from rover_iba.bench.sensitivity import HEADING_ERRORS_RAD, NUDGES, Trial, main, nudged, table
from rover_iba.config import load_rover_config
from rover_iba.world import load_world

from .conftest import WORLDS


def test_nudges_move_the_start_by_a_millimetre_and_nothing_else() -> None:
    w = load_world(WORLDS / "empty.toml")
    assert NUDGES[0] == (0.0, 0.0, 0.0)
    for n in NUDGES:
        m = nudged(w, n)
        assert abs(m.start.x_m - w.start.x_m - n[0]) < 1e-12 and abs(m.start.y_m - w.start.y_m - n[1]) < 1e-12
        assert abs(m.start.yaw_rad - w.start.yaw_rad - n[2]) < 1e-12
        assert m.goal == w.goal and m.obstacles == w.obstacles


def test_the_table_counts_each_outcome_and_marks_a_flip() -> None:
    w = load_world(WORLDS / "empty.toml")
    trials = [Trial("empty", NUDGES[0], "reached", 29.7), Trial("empty", NUDGES[1], "reached", 29.9),
              Trial("empty", NUDGES[2], "timeout", 140.0)]
    row = table([w], trials).splitlines()[-1]
    assert row == "| empty | reached | 2/3 | reached 2 (29.7-29.9), timeout 1 (140.0) | yes |"
    steady = table([w], trials[:1]).splitlines()[-1]
    assert steady == "| empty | reached | 1/1 | reached 1 (29.7) |  |"


def test_the_command_runs_every_start_and_writes_the_table(tmp_path: Path) -> None:
    out = tmp_path / "t.md"
    short = tmp_path / "short.toml"     # the empty world with its goal 3 m off: six runs in a second
    short.write_text((WORLDS / "empty.toml").read_text().replace('name = "empty"', 'name = "short"')
                     .replace("x_m = 30.0", "x_m = 3.0"))
    configs = WORLDS.parent
    assert main(["--worlds", str(short), "--sensors", str(configs / "sensors" / "lidar72.toml"),
                 "--vehicle", str(configs / "rover.toml"), "--jobs", "1", "--markdown", str(out)]) == 0
    text = out.read_text()
    assert f"| short | reached | {len(NUDGES)}/{len(NUDGES)} | reached {len(NUDGES)} (" in text
    heading = text[text.index("## Heading sensitivity"):]
    n = len(HEADING_ERRORS_RAD) + 1      # and the own start's run
    assert f"| short | reached | {n}/{n} | reached {n} (" in heading


def test_a_heading_error_turns_what_the_planner_believes_not_the_rover() -> None:
    """The planner steers its believed heading at the goal, so the true track runs off to the side
    the error says (believed minus true: +3 deg heads the rover 3 deg west of the goal, toward -y
    in the world frame of x north, y east), and the position it is given, the truth, still brings
    it to the goal."""
    w = load_world(WORLDS / "empty.toml")
    config = load_rover_config(WORLDS.parent / "rover.toml", WORLDS.parent / "sensors" / "lidar72.toml")
    straight = run_episode(w, "iba", config)
    off = run_episode(w, "iba", config, heading_error_rad=math.radians(3.0))
    assert straight.outcome == off.outcome == "reached"
    y_straight = [r.y_m for r in straight.trajectory]
    y_off = [r.y_m for r in off.trajectory]
    assert max(abs(y) for y in y_straight) < 0.01
    # a 3 deg error, corrected only by aiming at the goal from where the rover is: it drifts
    # sideways by decimetres over 30 m, to the side opposite the error's sign
    assert min(y_off) < -0.1 and max(y_off) < 0.01
    assert off.path_length_m > straight.path_length_m
