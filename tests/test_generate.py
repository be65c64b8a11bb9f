"""The random world generator: deterministic, valid files, honest reachable flags."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_iba.bench.generate import generate_world, generate_worlds, main_generate
from rover_iba.bench.optimal import is_reachable
from rover_iba.geometry import point_in_polygon, polygon_is_simple
from rover_iba.world import CircleObstacle, World, load_world

R = 0.3


def _check_world(world: World, radius: float = R) -> None:
    solids = world.solids
    for p in (world.start.point, world.goal):
        assert solids.clearance(p.x_m, p.y_m) >= radius + 0.3 - 1e-9
    assert world.straight_line_m >= 10.0
    assert world.boundary is not None
    xs = [x for x, _ in world.boundary]
    ys = [y for _, y in world.boundary]
    assert 20.0 <= max(xs) - min(xs) <= 40.0 and 20.0 <= max(ys) - min(ys) <= 40.0
    assert 0 < len(world.obstacles) <= 40
    for ob in world.obstacles:
        if isinstance(ob, CircleObstacle):
            assert ob.radius_m > 0
        else:
            assert polygon_is_simple(ob.as_array())
    bearing = world.start.point.bearing_to(world.goal)
    assert abs(math.remainder(bearing - world.start.yaw_rad, math.tau)) < 1e-3


def test_same_seed_gives_same_bytes(tmp_path: Path) -> None:
    a = generate_worlds(4, 11, tmp_path / "a")
    b = generate_worlds(4, 11, tmp_path / "b")
    assert [p.name for p in a] == [f"gen-11-{i}.toml" for i in range(4)]
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]
    # World i does not depend on how many were generated with it.
    c = generate_worlds(2, 11, tmp_path / "c")
    assert [p.read_bytes() for p in c] == [p.read_bytes() for p in a[:2]]
    d = generate_worlds(2, 12, tmp_path / "d")
    assert [p.read_bytes() for p in d] != [p.read_bytes() for p in a[:2]]


def test_generated_files_load_and_flags_agree(tmp_path: Path) -> None:
    for path in generate_worlds(6, 4, tmp_path):
        world = load_world(path)
        assert world.name == path.stem
        assert world.reachable is is_reachable(world, R)
        _check_world(world)


def test_both_outcomes_occur_at_a_plausible_rate() -> None:
    flags = [generate_world(21, i).reachable for i in range(40)]
    assert True in flags and False in flags
    assert 0.65 <= sum(bool(f) for f in flags) / len(flags) <= 0.97


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), index=st.integers(0, 1000))
def test_generated_world_properties(seed: int, index: int) -> None:
    world = generate_world(seed, index)
    _check_world(world)
    assert world.reachable is is_reachable(world, R)
    # The answer holds with a margin: a robot 0.1 m larger gets the same one.
    assert world.reachable is is_reachable(world, R + 0.1)


def test_start_and_goal_clearance_for_other_radii() -> None:
    for seed in range(3):
        world = generate_world(seed, 0, radius_m=0.5)
        _check_world(world, radius=0.5)
        assert "0.5 m" in world.description


def test_start_goal_inside_boundary_and_free() -> None:
    for i in range(5):
        world = generate_world(99, i)
        boundary = world.solids.boundary
        assert boundary is not None
        for p in (world.start.point, world.goal):
            assert point_in_polygon(p.x_m, p.y_m, boundary)
            assert not world.solids.inside_solid(p.x_m, p.y_m)


def test_main_generate_prints_one_line_per_world(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "worlds"
    assert main_generate(["--count", "3", "--seed", "5", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3
    for i, line in enumerate(lines):
        name, flag = line.split("\t")[:2]
        assert name == f"gen-5-{i}"
        world = load_world(out / f"{name}.toml")
        assert flag == f"reachable={'true' if world.reachable else 'false'}"


@pytest.mark.parametrize("argv", [
    ["--count", "-1", "--seed", "1", "--out", "x"],
    ["--count", "1", "--seed", "-1", "--out", "x"],
    ["--count", "1", "--seed", "1", "--out", "x", "--radius-m", "0"],
    ["--count", "1", "--seed", "1"],
])
def test_main_generate_rejects_bad_arguments(argv: list[str], tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        main_generate(argv)
    assert info.value.code == 2
    assert not (tmp_path / "x").exists()
