"""rover_iba.bench.sensitivity: the start-nudge table."""

from __future__ import annotations

from pathlib import Path

from rover_iba.bench.sensitivity import NUDGES, Trial, main, nudged, table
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
    assert f"| short | reached | {len(NUDGES)}/{len(NUDGES)} | reached {len(NUDGES)} (" in out.read_text()
