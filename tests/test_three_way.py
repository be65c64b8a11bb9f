"""The three-way rig's table (sitl/rigs/three_way.py): one row per world and layout, contacts
shown, the genuine/offline ratio only where both reached."""

from __future__ import annotations

import math
from pathlib import Path

from sitl.rigs.three_way import table


def test_the_table_shows_contacts_and_the_ratio_only_where_both_reached() -> None:
    rows = [
        {"world": "paper", "sensors": "lidar72", "offline": {"outcome": "reached", "path_m": 60.0, "contacts": 0},
         "bundled": {"outcome": "reached", "path_m": 61.0, "contacts": 0},
         "genuine": {"outcome": "reached", "path_m": 66.0, "contacts": 2}},
        {"world": "rooms", "sensors": "ardupilot8", "offline": {"outcome": "reached", "path_m": 50.0, "contacts": 0},
         "bundled": {"outcome": "timeout", "path_m": None, "contacts": 0}},
    ]
    lines = table(rows).splitlines()
    assert len(lines) == 4
    assert lines[2] == ("| paper | lidar72 | reached, 60.0 m | reached, 61.0 m | reached, 66.0 m, **2 contacts** "
                        "| 1.10 |")
    assert lines[3] == "| rooms | ardupilot8 | reached, 50.0 m | timeout | not run |  |"


def test_an_outcome_comes_from_the_truth_within_one_limit() -> None:
    from sitl.rigs.three_way import classify
    assert classify(True, 100.0, 300.0, "reached") == "reached"
    assert classify(True, 301.0, 300.0, "reached") == "timeout"            # there, but too late
    assert classify(False, None, 300.0, "reached") == "said reached, not in truth"
    assert classify(False, None, 300.0, "unreachable") == "unreachable"
    assert classify(False, None, 300.0, "wall budget ran out") == "wall budget ran out"


def test_one_truth_reader_serves_both_sitls_and_drops_a_row_cut_short(tmp_path: Path) -> None:
    from sitl.rigs.head_to_head import read_truth
    bundled = tmp_path / "bundled.csv"
    bundled.write_text("t_s,x_m,y_m,yaw_rad,speed_mps,collided\n0.0,1.0,2.0,0,0,0\n0.02,1.1,2.0,0,0.5,1\n0.04,1.2")
    attached = tmp_path / "attached.csv"
    attached.write_text("t_s,x_m,y_m,yaw_rad,speed_mps,collided,clearance_m\n0.0,1.0,2.0,0,0,0,0.75\n")
    b, a = read_truth(bundled), read_truth(attached)
    assert b.shape == (2, 5) and math.isnan(b[0, 3]) and b[1, 4] == 1.0
    assert a.tolist() == [[0.0, 1.0, 2.0, 0.75, 0.0]]
    assert read_truth(tmp_path / "missing.csv").shape == (0, 5)
