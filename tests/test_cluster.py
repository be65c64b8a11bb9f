"""``--cluster``: the address forms, and a 2-worker LocalCluster giving what ``--jobs 2`` gives."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from rover_iba.bench import cli
from rover_iba.bench.cluster import ClusterAddress, parse_cluster
from rover_iba.errors import ConfigError
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import PolygonObstacle, World, world_to_toml

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "configs" / "rover.toml"
LIDAR = ROOT / "configs" / "sensors" / "lidar72.toml"

# Timing depends on the machine, its load and the executor; everything else must be identical.
TIMING = {"wall_time_s", "planner_step_ms_p50", "planner_step_ms_p99", "speed_factor",
          "elapsed_s", "created_utc", "jobs", "cluster", "load_average_1min"}


def test_address_forms() -> None:
    assert parse_cluster("local:2") == ClusterAddress(None, 2)
    assert parse_cluster("tcp://127.0.0.1:8786") == ClusterAddress("tcp://127.0.0.1:8786", 0)
    assert parse_cluster("tcp://sched.lab:8786").scheduler == "tcp://sched.lab:8786"
    for bad in ("local:0", "local:two", "tcp://host", "tcp://host:99999", "host:8786",
                "inproc://x", ""):
        with pytest.raises(ConfigError) as caught:
            parse_cluster(bad)
        assert caught.value.source == "--cluster"


def test_jobs_and_cluster_are_exclusive(tmp_path: Path) -> None:
    argv = ["run", "--worlds", str(ROOT / "configs" / "worlds" / "empty.toml"), "--jobs", "2",
            "--cluster", "local:2", "--json", str(tmp_path / "r.json")]
    assert cli.main(argv) == 2


def _strip_timing(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip_timing(v) for k, v in value.items() if k not in TIMING}
    if isinstance(value, list):
        return [_strip_timing(v) for v in value]
    return value


@pytest.fixture(scope="module")
def worlds_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("worlds")
    for name, y0 in (("block-left", -1.5), ("block-right", -0.5)):
        world = World(name=name, reachable=True, start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(10.0, 0.0),
                      boundary=((-3.0, -6.0), (13.0, -6.0), (13.0, 6.0), (-3.0, 6.0)),
                      obstacles=(PolygonObstacle(((4.0, y0), (6.0, y0), (6.0, y0 + 2.0),
                                                  (4.0, y0 + 2.0))),))
        (d / f"{name}.toml").write_text(world_to_toml(world), encoding="utf-8")
    return d


def _run(worlds: Path, out: Path, *where: str) -> dict[str, Any]:
    argv = ["run", "--worlds", str(worlds), "--algorithms", "iba,distbug-paper",
            "--vehicle", str(VEHICLE), "--sensors", str(LIDAR), "--noise", "0.02",
            "--dropout", "0.02", "--seed", "5", "--param", "follow_margin_m=0.3,0.45",
            "--time-limit", "120", "--json", str(out / "results.json"), *where]
    assert cli.main(argv) == 0
    doc: dict[str, Any] = json.loads((out / "results.json").read_text(encoding="utf-8"))
    return doc


@pytest.mark.slow
def test_a_local_cluster_gives_the_results_of_the_process_pool(
        worlds_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("distributed")
    pool = _run(worlds_dir, tmp_path / "jobs", "--jobs", "2")
    dask = _run(worlds_dir, tmp_path / "dask", "--cluster", "local:2")
    # The local workers run without the allocator setting that halves their speed.
    assert "MALLOC_TRIM_THRESHOLD_" not in capsys.readouterr().err
    assert len(pool["runs"]) == 2 * 2 * 2
    assert dask["meta"]["cluster"] == "local:2" and dask["meta"]["jobs"] == 2
    assert _strip_timing(dask) == _strip_timing(pool)
    # With noise on, matching results show that each episode's random stream comes from its
    # spec alone, not from the process it ran in; and the runs are not all one run.
    assert len({r["path_length_m"] for r in pool["runs"]}) > 1
