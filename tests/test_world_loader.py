"""World files: the public suite loads, and every kind of bad file fails with file and key named."""

from __future__ import annotations

import math
import tomllib
from dataclasses import fields
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rover_iba.errors import WorldError
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import (
    CircleObstacle,
    Home,
    PolygonObstacle,
    World,
    load_world,
    load_worlds,
    world_from_dict,
    world_to_toml,
)

WORLDS_DIR = Path(__file__).resolve().parent.parent / "configs" / "worlds"
SUITE_FILES = sorted(WORLDS_DIR.glob("*.toml"))

GOOD = """\
name = "good"
description = "a valid world to mutate"
reachable = true

[start]
x_m = 0.0
y_m = 0.0
yaw_deg = 0.0

[goal]
x_m = 20.0
y_m = 0.0

[boundary]
points = [[-5.0, -10.0], [25.0, -10.0], [25.0, 10.0], [-5.0, 10.0]]

[[obstacles]]
kind = "polygon"
points = [[8.0, -2.0], [12.0, -2.0], [12.0, 2.0], [8.0, 2.0]]

[[obstacles]]
kind = "circle"
center = [15.0, 5.0]
radius_m = 1.0
"""


def _write(tmp_path: Path, text: str | bytes, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def _expect_error(path: Path, key: str) -> WorldError:
    with pytest.raises(WorldError) as info:
        load_world(path)
    err = info.value
    message = str(err)
    assert str(path) in message, message
    assert f": {key}: " in message, message
    assert err.source == str(path)
    assert err.key == key
    assert err.expected  # says what was expected
    return err


def test_good_template_loads(tmp_path: Path) -> None:
    world = load_world(_write(tmp_path, GOOD, "good.toml"))
    assert world.name == "good"
    assert len(world.obstacles) == 2
    assert world.home == Home()
    assert world.reachable is True


# ------------------------------------------------------------------ the public suite

def test_suite_has_enough_worlds() -> None:
    assert len(SUITE_FILES) >= 15


@pytest.mark.parametrize("path", SUITE_FILES, ids=[p.stem for p in SUITE_FILES])
def test_suite_world_loads(path: Path) -> None:
    world = load_world(path)
    assert world.name == path.stem
    assert world.description.strip()
    assert world.reachable is not None
    assert 15.0 <= world.straight_line_m <= 60.0
    # The start faces the goal (within 10 degrees).
    bearing = world.start.point.bearing_to(world.goal)
    assert abs(math.remainder(bearing - world.start.yaw_rad, math.tau)) < math.radians(10.0)
    # Obstacles keep their distance from start and goal.
    for p in (world.start.point, world.goal):
        assert world.solids.clearance(p.x_m, p.y_m) >= 1.2


def test_suite_names_unique_and_match_stems() -> None:
    worlds = load_worlds(WORLDS_DIR)
    names = [w.name for w in worlds]
    assert len(set(names)) == len(names) == len(SUITE_FILES)
    assert set(names) == {p.stem for p in SUITE_FILES}


def test_suite_has_required_worlds() -> None:
    required = {"paper", "paper-mirrored", "empty", "single-block", "two-blocks", "long-wall",
                "u-trap", "h-shape", "spiral", "comb", "narrow-doorway", "rooms", "clutter",
                "clutter-dense", "circles", "goal-enclosed", "start-enclosed", "corridor"}
    assert required <= {p.stem for p in SUITE_FILES}


def test_paper_worlds_mirror_each_other() -> None:
    paper = load_world(WORLDS_DIR / "paper.toml")
    mirrored = load_world(WORLDS_DIR / "paper-mirrored.toml")
    assert paper.straight_line_m == pytest.approx(52.4)
    assert "reconstruction" in paper.description
    flip = {tuple(sorted((x, -y) for x, y in o.points))
            for o in paper.obstacles if isinstance(o, PolygonObstacle)}
    assert flip == {tuple(sorted(o.points))
                    for o in mirrored.obstacles if isinstance(o, PolygonObstacle)}


# ------------------------------------------------------------------ bad files, one per case

@pytest.mark.parametrize(("old", "new", "key"), [
    ('[start]\nx_m = 0.0\ny_m = 0.0\nyaw_deg = 0.0\n', "", "start"),
    ('[goal]\nx_m = 20.0\ny_m = 0.0\n', "", "goal"),
    ("[start]\nx_m = 0.0\n", "[start]\n", "start.x_m"),
    ("[goal]\nx_m = 20.0\ny_m = 0.0\n", "[goal]\nx_m = 20.0\n", "goal.y_m"),
    ('name = "good"\n', "", "name"),
], ids=["start", "goal", "start.x_m", "goal.y_m", "name"])
def test_missing_key(tmp_path: Path, old: str, new: str, key: str) -> None:
    assert old in GOOD
    _expect_error(_write(tmp_path, GOOD.replace(old, new)), key)


@pytest.mark.parametrize(("old", "new", "key"), [
    ("[start]\nx_m = 0.0", '[start]\nx_m = "zero"', "start.x_m"),
    ("[start]\nx_m = 0.0", "[start]\nx_m = true", "start.x_m"),
    ('name = "good"', "name = 3", "name"),
    ("reachable = true", 'reachable = "yes"', "reachable"),
    ("center = [15.0, 5.0]", "center = [15.0]", "obstacles[1].center"),
    ("radius_m = 1.0", 'radius_m = "1"', "obstacles[1].radius_m"),
], ids=["string-number", "bool-number", "int-name", "string-bool", "short-point", "string-radius"])
def test_wrong_type(tmp_path: Path, old: str, new: str, key: str) -> None:
    assert old in GOOD
    _expect_error(_write(tmp_path, GOOD.replace(old, new)), key)


OBSTACLE0 = "points = [[8.0, -2.0], [12.0, -2.0], [12.0, 2.0], [8.0, 2.0]]"


def test_self_intersecting_polygon(tmp_path: Path) -> None:
    bow_tie = "points = [[8.0, -2.0], [12.0, 2.0], [12.0, -2.0], [8.0, 2.0]]"
    err = _expect_error(_write(tmp_path, GOOD.replace(OBSTACLE0, bow_tie)), "obstacles[0].points")
    assert "simple" in err.expected


def test_fewer_than_three_vertices(tmp_path: Path) -> None:
    two = "points = [[8.0, -2.0], [12.0, -2.0]]"
    err = _expect_error(_write(tmp_path, GOOD.replace(OBSTACLE0, two)), "obstacles[0].points")
    assert "at least 3" in err.expected


@pytest.mark.parametrize("points", [
    "[[8.0, -2.0], [12.0, -2.0], [12.0, -2.0], [12.0, 2.0], [8.0, 2.0]]",
    "[[8.0, -2.0], [12.0, -2.0], [10.0, 0.0], [12.0, 2.0], [8.0, 2.0], [10.0, 0.0]]",
], ids=["consecutive", "pinched"])
def test_repeated_vertex(tmp_path: Path, points: str) -> None:
    _expect_error(_write(tmp_path, GOOD.replace(OBSTACLE0, f"points = {points}")),
                  "obstacles[0].points")


def test_start_inside_obstacle(tmp_path: Path) -> None:
    text = GOOD.replace("[start]\nx_m = 0.0", "[start]\nx_m = 10.0")
    err = _expect_error(_write(tmp_path, text), "start")
    assert "obstacles[0]" in err.expected


def test_goal_inside_obstacle(tmp_path: Path) -> None:
    text = GOOD.replace("[goal]\nx_m = 20.0\ny_m = 0.0", "[goal]\nx_m = 15.0\ny_m = 5.5")
    err = _expect_error(_write(tmp_path, text), "goal")
    assert "obstacles[1]" in err.expected


def test_goal_outside_boundary(tmp_path: Path) -> None:
    text = GOOD.replace("[goal]\nx_m = 20.0", "[goal]\nx_m = 30.0")
    err = _expect_error(_write(tmp_path, text), "goal")
    assert "boundary" in err.expected


@pytest.mark.parametrize("value", ["nan", "+nan", "-nan"])
def test_nan(tmp_path: Path, value: str) -> None:
    err = _expect_error(_write(tmp_path, GOOD.replace("y_m = 0.0\nyaw_deg", f"y_m = {value}\nyaw_deg")),
                        "start.y_m")
    assert "finite" in err.expected


@pytest.mark.parametrize(("old", "new", "key"), [
    ("yaw_deg = 0.0", "yaw_deg = inf", "start.yaw_deg"),
    ("[goal]\nx_m = 20.0", "[goal]\nx_m = -inf", "goal.x_m"),
    ("[[8.0, -2.0], [12.0", "[[8.0, -2.0], [inf", "obstacles[0].points[1]"),
], ids=["yaw", "goal", "vertex"])
def test_inf(tmp_path: Path, old: str, new: str, key: str) -> None:
    err = _expect_error(_write(tmp_path, GOOD.replace(old, new)), key)
    assert "finite" in err.expected


@pytest.mark.parametrize("radius", ["0.0", "-1.0", "0"])
def test_non_positive_circle_radius(tmp_path: Path, radius: str) -> None:
    err = _expect_error(_write(tmp_path, GOOD.replace("radius_m = 1.0", f"radius_m = {radius}")),
                        "obstacles[1].radius_m")
    assert "positive" in err.expected


def test_unknown_obstacle_kind(tmp_path: Path) -> None:
    text = GOOD.replace('kind = "circle"', 'kind = "ellipse"')
    err = _expect_error(_write(tmp_path, text), "obstacles[1].kind")
    assert "ellipse" in err.expected


def test_missing_obstacle_kind(tmp_path: Path) -> None:
    _expect_error(_write(tmp_path, GOOD.replace('kind = "circle"\n', "")), "obstacles[1].kind")


def test_unknown_top_level_key(tmp_path: Path) -> None:
    err = _expect_error(_write(tmp_path, 'gaol = "typo"\n' + GOOD), "gaol")
    assert "unknown key" in err.expected


@pytest.mark.parametrize(("old", "new", "key"), [
    ("yaw_deg = 0.0", "yaw = 90.0", "start.yaw"),
    ("[goal]\nx_m = 20.0", "[goal]\nz_m = 1.0\nx_m = 20.0", "goal.z_m"),
    ("radius_m = 1.0", "radius_m = 1.0\nheight_m = 2.0", "obstacles[1].height_m"),
    ("[boundary]\n", "[boundary]\nclosed = true\n", "boundary.closed"),
], ids=["start", "goal", "circle", "boundary"])
def test_unknown_nested_key(tmp_path: Path, old: str, new: str, key: str) -> None:
    _expect_error(_write(tmp_path, GOOD.replace(old, new)), key)


def test_invalid_toml_syntax(tmp_path: Path) -> None:
    err = _expect_error(_write(tmp_path, GOOD.replace('name = "good"', 'name = "good')), "<toml>")
    assert "TOML" in err.expected


def test_non_utf8_file(tmp_path: Path) -> None:
    data = GOOD.replace("a valid world", "a caf\u00e9 world").encode("latin-1")
    err = _expect_error(_write(tmp_path, data), "<file>")
    assert "UTF-8" in err.expected


def test_missing_file(tmp_path: Path) -> None:
    _expect_error(tmp_path / "nowhere.toml", "<file>")


def test_duplicate_names_in_directory(tmp_path: Path) -> None:
    _write(tmp_path, GOOD, "a.toml")
    second = _write(tmp_path, GOOD, "b.toml")
    with pytest.raises(WorldError) as info:
        load_worlds(tmp_path)
    message = str(info.value)
    assert str(second) in message
    assert ": name: " in message
    assert "duplicate" in message
    assert str(tmp_path / "a.toml") in message


@pytest.mark.parametrize(("yaw_deg", "yaw_rad"), [
    ("90.0", math.pi / 2), ("270.0", -math.pi / 2), ("-180.0", math.pi), ("720.5", math.radians(0.5)),
])
def test_yaw_is_wrapped(tmp_path: Path, yaw_deg: str, yaw_rad: float) -> None:
    world = load_world(_write(tmp_path, GOOD.replace("yaw_deg = 0.0", f"yaw_deg = {yaw_deg}")))
    assert world.start.yaw_rad == pytest.approx(yaw_rad, abs=1e-12)
    assert -math.pi < world.start.yaw_rad <= math.pi


def test_closed_ring_is_tolerated(tmp_path: Path) -> None:
    closed = "points = [[8.0, -2.0], [12.0, -2.0], [12.0, 2.0], [8.0, 2.0], [8.0, -2.0]]"
    world = load_world(_write(tmp_path, GOOD.replace(OBSTACLE0, closed)))
    first = world.obstacles[0]
    assert isinstance(first, PolygonObstacle) and len(first.points) == 4


# ------------------------------------------------------------------ round trips

def _same_world(a: World, b: World) -> None:
    for f in fields(World):
        if f.name != "source":
            assert getattr(a, f.name) == getattr(b, f.name), f.name


@pytest.mark.parametrize("path", SUITE_FILES, ids=[p.stem for p in SUITE_FILES])
def test_suite_round_trip(path: Path, tmp_path: Path) -> None:
    world = load_world(path)
    again = load_world(_write(tmp_path, world_to_toml(world), "again.toml"))
    _same_world(world, again)
    assert again.source != world.source


def test_round_trip_of_built_world(tmp_path: Path) -> None:
    world = World(
        name="built", description='quotes " and \\ and\nnewline',
        start=Pose2D(1.5, -2.25, math.radians(90.0)), goal=Point2D(30.125, 4.0),
        obstacles=(PolygonObstacle(((10.0, -1.0), (12.0, -1.0), (11.0, 1.0))),
                   CircleObstacle(20.0, 0.0, 1.5)),
        boundary=((-5.0, -10.0), (40.0, -10.0), (40.0, 10.0), (-5.0, 10.0)),
        reachable=False, home=Home(47.3977, 8.5456, 488.0))
    again = load_world(_write(tmp_path, world_to_toml(world), "built.toml"))
    _same_world(world, again)


_TEXT = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=40)


@settings(max_examples=60, deadline=None)
@given(name=_TEXT.filter(lambda s: s.strip() != ""), description=_TEXT,
       x=st.floats(-1e4, 1e4), y=st.floats(-1e4, 1e4), yaw_deg=st.floats(-179.0, 179.0))
def test_round_trip_property(name: str, description: str, x: float, y: float,
                             yaw_deg: float) -> None:
    world = World(name=name, description=description,
                  start=Pose2D(round(x, 6), round(y, 6), math.radians(round(yaw_deg, 6))),
                  goal=Point2D(round(x + 25.0, 6), round(y, 6)))
    again = world_from_dict(tomllib.loads(world_to_toml(world)))
    assert again.name == name
    assert again.description == description
    assert again.start.x_m == world.start.x_m and again.start.y_m == world.start.y_m
    assert again.start.yaw_rad == pytest.approx(world.start.yaw_rad, abs=1e-9)
    assert again.goal == world.goal
