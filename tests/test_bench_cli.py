"""The benchmark command line end to end: results schema, files, determinism and usage errors.

Episodes run on two tiny worlds written here (an empty field and one block on the start-goal
line) with the ``iba`` and ``bug2`` planners, so the whole module takes a few seconds.
"""

from __future__ import annotations

import importlib.util
import io
import json
import math
from pathlib import Path
from typing import Any

import pytest

from rover_iba.bench import cli
from rover_iba.bench.report import main_report
from rover_iba.bench.runner import TRAJECTORY_HEADER
from rover_iba.bench.suite import OUTCOMES, RunRecord, clean_json, summarise
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import PolygonObstacle, World, world_to_toml

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "configs" / "rover.toml"
LIDAR = ROOT / "configs" / "sensors" / "lidar72.toml"
HAS_MATPLOTLIB = importlib.util.find_spec("matplotlib") is not None

# Written with the project's own serialiser, so these stay valid world files by construction.
EMPTY = world_to_toml(World(name="empty", description="nothing between start and goal",
                            reachable=True, start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(6.0, 0.0)))
SINGLE_BLOCK = world_to_toml(World(
    name="single-block", description="one 2 m block on the start-goal line, inside a fence",
    reachable=True, start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(9.0, 0.0),
    boundary=((-3.0, -6.0), (12.0, -6.0), (12.0, 6.0), (-3.0, 6.0)),
    obstacles=(PolygonObstacle(((3.5, -1.0), (5.5, -1.0), (5.5, 1.0), (3.5, 1.0))),)))

RUN_KEYS = {"world", "algorithm", "sensors", "outcome", "path_length_m", "time_s",
            "optimal_length_m", "straight_line_m", "min_clearance_m", "steps",
            "planner_step_ms_p50", "planner_step_ms_p99", "trajectory_file", "reachable",
            "noise_sigma_frac", "dropout_prob", "seed", "wall_time_s", "note"}
GROUP_KEYS = {"algorithm", "sensors", "runs", "reached", "unreachable", "collision", "timeout",
              "success_rate_reachable", "correct_unreachable_rate", "ratio_mean",
              "ratio_median", "time_mean_s", "planner_step_ms_p99", "speed_factor"}
# Timing depends on the machine and the load; everything else must repeat exactly.
WALL_CLOCK_KEYS = {"wall_time_s", "planner_step_ms_p50", "planner_step_ms_p99"}


def _no_nan(text: str) -> dict[str, Any]:
    def reject(token: str) -> None:
        raise AssertionError(f"results.json contains {token}")

    doc: dict[str, Any] = json.loads(text, parse_constant=reject)
    return doc


def _run_args(worlds: Path, out: Path, jobs: int, *extra: str) -> list[str]:
    return ["run", "--worlds", str(worlds), "--algorithms", "iba,bug2",
            "--vehicle", str(VEHICLE), "--sensors", str(LIDAR), "--jobs", str(jobs),
            "--time-limit", "120", "--json", str(out / "results.json"), *extra]


@pytest.fixture(scope="module")
def worlds_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("worlds")
    (d / "empty.toml").write_text(EMPTY, encoding="utf-8")
    (d / "single-block.toml").write_text(SINGLE_BLOCK, encoding="utf-8")
    return d


@pytest.fixture(scope="module")
def bench_out(worlds_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bench")
    extra = ["--trajectories", str(out / "traj"), "--summary", str(out / "summary.md")]
    if HAS_MATPLOTLIB:
        extra += ["--plots", str(out / "plots")]
    assert cli.main(_run_args(worlds_dir, out, 1, *extra)) == 0
    return out


@pytest.fixture(scope="module")
def results(bench_out: Path) -> dict[str, Any]:
    return _no_nan((bench_out / "results.json").read_text(encoding="utf-8"))


def test_every_world_and_algorithm_has_one_complete_run(results: dict[str, Any]) -> None:
    runs = results["runs"]
    assert sorted((r["world"], r["algorithm"]) for r in runs) == [
        ("empty", "bug2"), ("empty", "iba"), ("single-block", "bug2"), ("single-block", "iba")]
    for r in runs:
        assert set(r) >= RUN_KEYS, RUN_KEYS - set(r)
        assert r["outcome"] in OUTCOMES
        assert r["sensors"] == "lidar72"
        assert r["reachable"] is True
        assert r["seed"] == 0 and r["noise_sigma_frac"] == 0.0 and r["dropout_prob"] == 0.0
        assert r["steps"] > 0
    # the narrowest gap the body fits, per world and on each of its runs: the block's 5 m to the
    # fence; a world with nothing in it has none
    gaps = {w["name"]: w["narrowest_gap_m"] for w in results["worlds"]}
    assert gaps["single-block"] == pytest.approx(5.0) and gaps["empty"] is None
    assert all(r["narrowest_gap_m"] == gaps[r["world"]] for r in runs)
    groups = results["summary"]["groups"]
    assert {(g["algorithm"], g["sensors"]) for g in groups} == {("iba", "lidar72"),
                                                              ("bug2", "lidar72")}
    for g in groups:
        assert set(g) >= GROUP_KEYS, GROUP_KEYS - set(g)
        assert g["runs"] == 2


def test_the_machine_s_load_is_recorded_beside_the_timings(results: dict[str, Any]) -> None:
    load = results["meta"]["load_average_1min"]
    assert set(load) == {"start", "end"} and all(v >= 0.0 for v in load.values())


def test_the_empty_world_is_reached_along_the_straight_line(results: dict[str, Any]) -> None:
    for r in (r for r in results["runs"] if r["world"] == "empty"):
        assert r["outcome"] == "reached", r
        assert r["optimal_length_m"] == pytest.approx(6.0, rel=1e-3)
        # The run ends inside the 0.3 m goal tolerance, so the ratio sits just under 1.
        assert 0.9 <= r["path_length_m"] / r["optimal_length_m"] <= 1.02
        assert r["path_ratio"] == pytest.approx(r["path_length_m"] / r["optimal_length_m"])


def test_the_block_world_has_a_detour_as_its_optimum(results: dict[str, Any]) -> None:
    block = [r for r in results["runs"] if r["world"] == "single-block"]
    assert all(r["optimal_length_m"] > r["straight_line_m"] for r in block)
    assert all(r["min_clearance_m"] is None or r["min_clearance_m"] >= 0.0 for r in block)


def test_trajectory_files_exist_with_the_header(results: dict[str, Any], bench_out: Path) -> None:
    for r in results["runs"]:
        assert r["trajectory_file"] is not None
        path = bench_out / r["trajectory_file"]
        assert path.name == f"{r['world']}__{r['algorithm']}__lidar72.csv"
        lines = path.read_text(encoding="utf-8").splitlines()
        assert lines[0] == ",".join(TRAJECTORY_HEADER)
        assert len(lines) - 1 == r["steps"] + (1 if r["outcome"] == "collision" else 0)
        first = lines[1].split(",")
        assert float(first[0]) == 0.0
        assert float(first[6]) == pytest.approx(r["straight_line_m"], abs=1e-3)


def test_summary_markdown_has_a_table_per_layout(bench_out: Path) -> None:
    text = (bench_out / "summary.md").read_text(encoding="utf-8")
    assert "## Sensors: lidar72" in text
    assert "| algorithm | reached | unreachable ok | collisions | timeouts |" in text
    assert "| single-block |" in text


@pytest.mark.skipif(not HAS_MATPLOTLIB, reason="matplotlib (the plot extra) is not installed")
def test_plots_are_written(bench_out: Path) -> None:
    for world in ("empty", "single-block"):
        for kind in ("paths", "distance"):
            png = bench_out / "plots" / f"{world}__lidar72__{kind}.png"
            assert png.is_file() and png.stat().st_size > 1000
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.skipif(not HAS_MATPLOTLIB, reason="matplotlib (the plot extra) is not installed")
def test_plot_redraws_from_saved_results(bench_out: Path, worlds_dir: Path,
                                         tmp_path: Path) -> None:
    code = cli.main(["plot", "--json", str(bench_out / "results.json"),
                     "--worlds", str(worlds_dir), "--plots", str(tmp_path)])
    assert code == 0
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "empty__lidar72__distance.png", "empty__lidar72__paths.png",
        "single-block__lidar72__distance.png", "single-block__lidar72__paths.png"]


def test_two_jobs_give_the_same_results_as_one(results: dict[str, Any], worlds_dir: Path,
                                               tmp_path: Path) -> None:
    assert cli.main(_run_args(worlds_dir, tmp_path, 2)) == 0
    again = _no_nan((tmp_path / "results.json").read_text(encoding="utf-8"))

    def stable(doc: dict[str, Any]) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k not in WALL_CLOCK_KEYS | {"trajectory_file"}}
                for r in doc["runs"]]

    assert stable(again) == stable(results)
    assert all(r["trajectory_file"] is None for r in again["runs"])


def test_report_writes_the_benchmarks_page(bench_out: Path, tmp_path: Path) -> None:
    page = tmp_path / "docs" / "benchmarks.md"
    argv = ["--json", str(bench_out / "results.json"), "--out", str(page),
            "--img", str(tmp_path / "docs" / "img"), "--figures", "single-block"]
    assert main_report(argv) == 0
    text = page.read_text(encoding="utf-8")
    assert "# Benchmarks" in text and "| iba |" in text
    if HAS_MATPLOTLIB:
        assert "](img/single-block__lidar72__paths.png)" in text
        assert (tmp_path / "docs" / "img" / "single-block__lidar72__paths.png").is_file()


def test_report_adds_markdown_sections_and_refuses_a_missing_one(bench_out: Path, tmp_path: Path) -> None:
    section = tmp_path / "sitl.md"
    section.write_text("## Bundled SITL\n\n| scenario | CPU |\n|---|---|\n| real time | 2.8 |\n")
    page = tmp_path / "page.md"
    base = ["--json", str(bench_out / "results.json"), "--out", str(page), "--img", str(tmp_path / "img")]
    assert main_report([*base, "--section", str(section)]) == 0
    text = page.read_text(encoding="utf-8")
    assert "## Bundled SITL" in text and text.index("## Bundled SITL") > text.index("## All worlds")
    assert main_report([*base, "--section", str(tmp_path / "missing.md")]) == 2


def test_an_unknown_algorithm_is_a_usage_error(worlds_dir: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    argv = _run_args(worlds_dir, tmp_path, 1)
    argv[argv.index("iba,bug2")] = "iba,bug9"
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "bug9" in err and "unknown algorithm" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "results.json").exists()


def test_a_missing_world_directory_is_a_usage_error(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(_run_args(tmp_path / "no-such-dir", tmp_path, 1)) == 2
    err = capsys.readouterr().err
    assert "no-such-dir" in err and "Traceback" not in err


def test_a_broken_world_file_is_a_usage_error_naming_the_key(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(EMPTY.replace("x_m = 6.0", 'x_m = "six"'), encoding="utf-8")
    assert cli.main(_run_args(bad, tmp_path, 1)) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "goal.x_m" in err


def test_out_of_range_noise_is_a_usage_error(worlds_dir: Path, tmp_path: Path) -> None:
    assert cli.main([*_run_args(worlds_dir, tmp_path, 1), "--noise", "2"]) == 2


# ---------------------------------------------------------------------------- no planner needed

def _record(world: str, outcome: str, reachable: bool, path: float | None = None,
            optimal: float | None = None, time_s: float = 10.0) -> RunRecord:
    ratio = path / optimal if outcome == "reached" and path and optimal else None
    return RunRecord(world=world, algorithm="iba", sensors="lidar72", outcome=outcome,
                     path_length_m=path, time_s=time_s, optimal_length_m=optimal,
                     straight_line_m=5.0, min_clearance_m=0.2, steps=100,
                     planner_step_ms_p50=0.1, planner_step_ms_p99=0.5 if path else 0.9,
                     trajectory_file=None, reachable=reachable, noise_sigma_frac=0.0,
                     dropout_prob=0.0, seed=0, wall_time_s=0.5, note="", path_ratio=ratio)


def test_summary_rates_count_reachable_and_unreachable_worlds_apart() -> None:
    records = [_record("a", "reached", True, 12.0, 10.0), _record("b", "reached", True, 15.0, 10.0),
               _record("c", "timeout", True), _record("d", "unreachable", False),
               _record("e", "timeout", False)]
    (g,) = summarise(records)
    assert (g.runs, g.reached, g.timeout, g.unreachable) == (5, 2, 2, 1)
    assert g.success_rate_reachable == pytest.approx(2 / 3)
    assert g.correct_unreachable_rate == pytest.approx(1 / 2)
    assert g.ratio_mean == pytest.approx(1.35) and g.ratio_median == pytest.approx(1.35)
    assert g.planner_step_ms_p99 == pytest.approx(0.9)
    assert g.speed_factor == pytest.approx(50.0 / 2.5)


def test_summary_of_unreached_runs_has_nulls_not_nan() -> None:
    (g,) = summarise([_record("a", "collision", True)])
    doc = g.to_json()
    assert doc["ratio_mean"] is None and doc["time_mean_s"] is None
    assert doc["correct_unreachable_rate"] is None
    json.dumps(doc, allow_nan=False)


def test_clean_json_replaces_non_finite_numbers() -> None:
    assert clean_json({"a": [math.nan, 1.0, math.inf], "b": (2, -math.inf)}) == {
        "a": [None, 1.0, None], "b": [2, None]}


def test_progress_is_silent_off_a_terminal_unless_verbose() -> None:
    quiet, chatty = io.StringIO(), io.StringIO()
    for stream, verbose in ((quiet, False), (chatty, True)):
        bar = cli.Progress(2, stream, verbose)
        bar.advance("first")
        bar.advance("second")
        bar.close()
    assert quiet.getvalue() == ""
    assert chatty.getvalue() == "[1/2] first\n[2/2] second\n"
