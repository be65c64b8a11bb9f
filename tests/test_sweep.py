"""Parameter sweeps: --param parsing and validation, the grid, and sweep runs end to end."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from rover_iba.bench import cli
from rover_iba.bench.sweep import param_grid, parse_param, planner_params, point_label
from rover_iba.config import RoverConfig
from rover_iba.errors import ConfigError
from rover_iba.planners.base import PlannerParams
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import PolygonObstacle, World, world_to_toml

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "configs" / "rover.toml"
LIDAR = ROOT / "configs" / "sensors" / "lidar72.toml"

BLOCK = world_to_toml(World(
    name="block", description="one 2 m block on the start-goal line, inside a fence",
    reachable=True, start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(9.0, 0.0),
    boundary=((-3.0, -6.0), (12.0, -6.0), (12.0, 6.0), (-3.0, 6.0)),
    obstacles=(PolygonObstacle(((3.5, -1.0), (5.5, -1.0), (5.5, 1.0), (3.5, 1.0))),)))


def test_values_take_the_field_s_type() -> None:
    assert parse_param("follow_margin_m=0.3,0.45") == ("follow_margin_m", (0.3, 0.45))
    name, values = parse_param("leave_confirm_steps=1,3")
    assert name == "leave_confirm_steps" and values == (1, 3)
    assert all(isinstance(v, int) for v in values)


@pytest.mark.parametrize(("text", "named", "says"), [
    ("follow_margn_m=0.3", "follow_margn_m", "unknown planner parameter"),
    ("follow_margin_m=0.3,wide", "follow_margin_m", "'wide'"),
    ("leave_confirm_steps=1.5", "leave_confirm_steps", "integer"),
    ("follow_margin_m=-0.1", "follow_margin_m", "0 or more"),
    ("radius_m=0", "radius_m", "above 0"),
    ("goal_margin_m=nan", "goal_margin_m", "finite"),
    ("follow_margin_m=", "follow_margin_m", "at least one value"),
    ("follow_margin_m=0.3,0.3", "follow_margin_m", "each value once"),
    ("follow_margin_m", "follow_margin_m", "NAME=V1,V2"),
])
def test_a_bad_option_is_an_error_naming_the_parameter(text: str, named: str, says: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse_param(text)
    assert caught.value.key == named and says in caught.value.expected


def test_the_grid_is_the_product_in_the_order_asked() -> None:
    grid = param_grid(["follow_margin_m=0.3,0.45", "leave_confirm_steps=1,2,3"])
    assert len(grid) == 6
    assert grid[0] == {"follow_margin_m": 0.3, "leave_confirm_steps": 1}
    assert grid[1] == {"follow_margin_m": 0.3, "leave_confirm_steps": 2}
    assert grid[5] == {"follow_margin_m": 0.45, "leave_confirm_steps": 3}
    assert point_label(grid[1]) == "follow_margin_m=0.3,leave_confirm_steps=2"
    assert param_grid([]) == [{}]
    with pytest.raises(ConfigError, match="more than once"):
        param_grid(["follow_margin_m=0.3", "follow_margin_m=0.45"])


def test_a_point_overrides_the_config_for_the_planner_only(lidar_config: RoverConfig) -> None:
    base = planner_params(lidar_config, {})
    assert base == PlannerParams.from_config(lidar_config.vehicle, lidar_config.planner,
                                          lidar_config.service.offline_lifetime_s)
    swept = planner_params(lidar_config, {"follow_margin_m": 0.2, "carve_history": 4})
    assert (swept.follow_margin_m, swept.carve_history) == (0.2, 4)
    assert swept.radius_m == base.radius_m


def _sweep_args(worlds: Path, out: Path, *extra: str) -> list[str]:
    return ["run", "--worlds", str(worlds), "--algorithms", "iba", "--vehicle", str(VEHICLE),
            "--sensors", str(LIDAR), "--jobs", "1", "--time-limit", "120",
            "--json", str(out / "results.json"), *extra]


@pytest.fixture(scope="module")
def worlds_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("worlds")
    (d / "block.toml").write_text(BLOCK, encoding="utf-8")
    return d


@pytest.fixture(scope="module")
def sweep(worlds_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("sweep")
    argv = _sweep_args(worlds_dir, out, "--param", "follow_margin_m=0.25,0.6",
                       "--trajectories", str(out / "traj"), "--summary", str(out / "summary.md"),
                       "--csv", str(out / "runs.csv"))
    assert cli.main(argv) == 0
    return out, json.loads((out / "results.json").read_text(encoding="utf-8"))


def test_each_run_records_its_point_and_the_point_reaches_the_planner(
        sweep: tuple[Path, dict[str, Any]]) -> None:
    out, doc = sweep
    runs = doc["runs"]
    assert [r["params"] for r in runs] == [{"follow_margin_m": 0.25}, {"follow_margin_m": 0.6}]
    assert all(r["outcome"] == "reached" for r in runs)
    # Were the value lost on the way, both runs would be the same run.
    assert runs[0]["path_length_m"] != runs[1]["path_length_m"]
    assert runs[0]["min_clearance_m"] != runs[1]["min_clearance_m"]
    assert doc["meta"]["params"] == [{"follow_margin_m": 0.25}, {"follow_margin_m": 0.6}]
    files = {r["trajectory_file"] for r in runs}
    assert len(files) == 2 and all((out / f).is_file() for f in files)


def test_the_summary_groups_by_the_point(sweep: tuple[Path, dict[str, Any]]) -> None:
    out, doc = sweep
    groups = doc["summary"]["groups"]
    assert [(g["algorithm"], g["params"]) for g in groups] == [
        ("iba", {"follow_margin_m": 0.25}), ("iba", {"follow_margin_m": 0.6})]
    assert all(g["runs"] == 1 for g in groups)
    text = (out / "summary.md").read_text(encoding="utf-8")
    assert "| algorithm | follow_margin_m | reached |" in text
    assert "| iba | 0.25 | 1/1 |" in text and "| iba | 0.6 | 1/1 |" in text
    assert "iba[follow_margin_m=0.25]" in text   # a per-world column per point
    header = (out / "runs.csv").read_text(encoding="utf-8").splitlines()[0].split(",")
    assert header[0] == "variant" and header[-1] == "param.follow_margin_m"


def test_a_point_gives_the_same_run_alone_as_in_the_grid(
        sweep: tuple[Path, dict[str, Any]], worlds_dir: Path, tmp_path: Path) -> None:
    _, doc = sweep
    assert cli.main(_sweep_args(worlds_dir, tmp_path, "--param", "follow_margin_m=0.6")) == 0
    (alone,) = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))["runs"]
    timing = {"wall_time_s", "planner_step_ms_p50", "planner_step_ms_p99", "trajectory_file"}
    assert ({k: v for k, v in alone.items() if k not in timing}
            == {k: v for k, v in doc["runs"][1].items() if k not in timing})


def test_an_unknown_parameter_is_a_one_line_usage_error(
        worlds_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(_sweep_args(worlds_dir, tmp_path, "--param", "wall_gap_m=1,2")) == 2
    err = capsys.readouterr().err
    assert "wall_gap_m" in err and "unknown planner parameter" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "results.json").exists()
