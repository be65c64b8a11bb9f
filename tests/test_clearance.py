"""Clearance as a distribution: per-step samples, their percentiles per run and per group."""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rover_iba.bench.report import clearance_target_cell, gap_radius_m
from rover_iba.bench.runner import run_episode
from rover_iba.bench.suite import RunRecord, read_trajectory, summarise, write_runs_csv, write_trajectory
from rover_iba.config import RoverConfig
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import PolygonObstacle, World

# A 4 m wide corridor along the start-goal line: the body is 2 - 0.3 = 1.7 m from each wall
# the whole way (the end walls are farther than that).
CORRIDOR = World(name="corridor", start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(20.0, 0.0),
                 boundary=((-5.0, -2.0), (25.0, -2.0), (25.0, 2.0), (-5.0, 2.0)))
# A block beside the line, 1 m off it: the rover passes it closer than it spends most of its time.
BESIDE = World(name="beside", start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(20.0, 0.0),
               boundary=((-5.0, -6.0), (25.0, -6.0), (25.0, 6.0), (-5.0, 6.0)),
               obstacles=(PolygonObstacle(((8.0, 1.0), (12.0, 1.0), (12.0, 3.0), (8.0, 3.0))),))


def test_a_straight_run_down_a_corridor_has_the_corridor_s_clearance_throughout(
        lidar_config: RoverConfig) -> None:
    result = run_episode(CORRIDOR, "iba", lidar_config, record=False)
    assert result.outcome == "reached"
    assert result.min_clearance_m == pytest.approx(1.7, abs=0.01)
    assert result.clearance_p5_m == pytest.approx(1.7, abs=0.01)
    assert result.clearance_median_m == pytest.approx(1.7, abs=0.01)


def test_the_percentiles_are_those_of_the_per_step_samples(lidar_config: RoverConfig) -> None:
    result = run_episode(BESIDE, "iba", lidar_config)
    assert result.outcome == "reached"
    rows = result.trajectory
    assert len(rows) == result.steps
    samples = np.array([r.clearance_m for r in rows])
    # Each sample is the clearance of the pose the planner saw at that step.
    radius = lidar_config.vehicle.radius_m
    for r in rows[:: max(1, len(rows) // 25)]:
        assert r.clearance_m == pytest.approx(BESIDE.solids.clearance(r.x_m, r.y_m) - radius, abs=1e-9)
    assert result.min_clearance_m == pytest.approx(samples.min())
    assert result.clearance_p5_m == pytest.approx(np.percentile(samples, 5, method="lower"))
    assert result.clearance_median_m == pytest.approx(np.median(samples), abs=0.02)
    # Passing the block is a short stretch: the 5th percentile sits well below the median.
    assert result.min_clearance_m <= result.clearance_p5_m < result.clearance_median_m - 0.3


def test_nothing_in_the_world_is_infinite_clearance_not_nan(lidar_config: RoverConfig) -> None:
    open_field = World(name="open", start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(5.0, 0.0))
    result = run_episode(open_field, "iba", lidar_config, record=False)
    assert math.isinf(result.min_clearance_m) and math.isinf(result.clearance_p5_m)
    assert math.isinf(result.clearance_median_m)


def test_trajectory_csv_keeps_the_clearance_and_old_files_still_read(
        lidar_config: RoverConfig, tmp_path: Path) -> None:
    result = run_episode(BESIDE, "bug2", lidar_config, time_limit_s=20.0)
    path = tmp_path / "t.csv"
    write_trajectory(path, result.trajectory)
    back = read_trajectory(path)
    assert [round(r.clearance_m, 4) for r in back] == [round(r.clearance_m, 4) for r in result.trajectory]
    old = tmp_path / "old.csv"
    lines = path.read_text(encoding="utf-8").splitlines()
    old.write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n", encoding="utf-8")
    rows = read_trajectory(old)
    assert len(rows) == len(back) and all(math.isnan(r.clearance_m) for r in rows)
    assert rows[3].x_m == back[3].x_m


def _record(world: str, min_m: float, p5_m: float, median_m: float) -> RunRecord:
    return RunRecord(world=world, algorithm="iba", sensors="lidar72", outcome="reached",
                     path_length_m=10.0, time_s=30.0, optimal_length_m=9.0, straight_line_m=8.0,
                     min_clearance_m=min_m, steps=300, planner_step_ms_p50=0.1,
                     planner_step_ms_p99=0.4, trajectory_file=None, reachable=True,
                     noise_sigma_frac=0.0, dropout_prob=0.0, seed=0, wall_time_s=0.2, note="",
                     path_ratio=10.0 / 9.0, clearance_p5_m=p5_m, clearance_median_m=median_m)


def test_a_group_reports_its_worst_minimum_and_the_typical_run_s_percentiles() -> None:
    records = [_record("a", 0.30, 0.40, 1.00), _record("b", 0.10, 0.20, 0.50),
               _record("c", 0.25, 0.35, 2.00)]
    (g,) = summarise(records)
    assert g.clearance_min_m == pytest.approx(0.10)
    assert g.clearance_p5_m == pytest.approx(0.35)
    assert g.clearance_median_m == pytest.approx(1.00)


def test_the_clearance_target_counts_only_worlds_whose_gaps_allow_it_and_names_each_short_one() -> None:
    # radius 0.3: the target holds where the narrowest gap is at least 2 * (0.3 + 0.25) = 1.1 m
    records = [replace(_record("wide", 0.30, 0.4, 1.0), narrowest_gap_m=3.0),
               replace(_record("open", 0.20, 0.4, 1.0), narrowest_gap_m=None),   # no gap at all
               replace(_record("tight", 0.10, 0.2, 1.0), narrowest_gap_m=1.0),   # not held to it
               replace(_record("timed-out", 0.05, 0.2, 1.0), narrowest_gap_m=3.0, outcome="timeout"),
               replace(_record("wide", 0.05, 0.2, 1.0), sensors="ardupilot8", narrowest_gap_m=3.0)]
    assert clearance_target_cell(records, "lidar72", 0.3) == "1/3 (short: open 0.20, timed-out 0.05 (timeout))"
    assert clearance_target_cell(records, "ardupilot8", 0.3) == "0/1 (short: wide 0.05)"
    assert clearance_target_cell(records, "lidar72", None) == "n/a"
    doc: dict[str, Any] = {"meta": {"vehicle": {"radius_m": 0.3}},
                           "worlds": [{"name": "wide", "narrowest_gap_m": 3.0},
                                      {"name": "open", "narrowest_gap_m": None}]}
    assert gap_radius_m(doc) == 0.3
    doc["worlds"].append({"name": "from-before-gaps"})
    assert gap_radius_m(doc) is None


def test_a_results_file_from_before_the_percentiles_still_loads() -> None:
    doc = asdict(_record("a", 0.3, 0.4, 1.0))
    for key in ("clearance_p5_m", "clearance_median_m", "params"):
        del doc[key]
    old = RunRecord.from_json(doc)
    assert old.clearance_p5_m is None and old.params == {} and old.variant == "iba"
    del doc["min_clearance_m"]
    with pytest.raises(ValueError, match="min_clearance_m"):
        RunRecord.from_json(doc)


def test_the_runs_csv_has_the_clearance_columns(tmp_path: Path) -> None:
    path = tmp_path / "runs.csv"
    write_runs_csv(path, [_record("a", 0.3, 0.4, 1.0), _record("b", 0.1, 0.2, 0.5)])
    with path.open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert [r["world"] for r in rows] == ["a", "b"]
    assert [float(r["clearance_p5_m"]) for r in rows] == [0.4, 0.2]
    assert rows[1]["min_clearance_m"] == "0.1" and rows[1]["clearance_median_m"] == "0.5"


# A block across the line whose near face is offset (1 m of it on one side, 5 m on the other), so
# the follower goes round a corner close by and along the long side of the block.
BLOCK = World(name="block", start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(24.0, 0.0),
              boundary=((-5.0, -12.0), (30.0, -12.0), (30.0, 12.0), (-5.0, 12.0)),
              obstacles=(PolygonObstacle(((10.0, -1.0), (16.0, -1.0), (16.0, 5.0), (10.0, 5.0))),))


def test_following_a_wall_keeps_the_preferred_margin_not_the_minimum(lidar_config: RoverConfig) -> None:
    """Closer to one wall than the preferred margin (after a corner or a re-meet) is not a doorway:
    the follower turns away until it has the margin back, instead of squeezing along the whole
    wall at the minimum (it kept a median 0.16 m where 0.45 m is asked before this was fixed)."""
    result = run_episode(BLOCK, "iba", lidar_config)
    assert result.outcome == "reached"
    following = np.array([r.clearance_m for r in result.trajectory if r.mode.startswith("follow")
                          and r.speed_mps > 0.1])
    assert len(following) > 50
    preferred = lidar_config.planner.follow_margin_m
    assert float(np.median(following)) >= 0.75 * preferred, np.percentile(following, [5, 50, 95])
    assert result.min_clearance_m >= lidar_config.planner.min_margin_m - 0.02
