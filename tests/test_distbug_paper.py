"""The IBA paper's DistBug (``distbug-paper``): its leave rule, and that every run ends safely."""

from __future__ import annotations

import itertools
import math

import pytest

from rover_iba.bench.runner import EpisodeResult, run_episode
from rover_iba.config import RoverConfig
from rover_iba.planners.distbug import LocalMinimumWatch
from rover_iba.types import Point2D, Pose2D
from rover_iba.world import PolygonObstacle, World, load_worlds

from .conftest import WORLDS

SUITE = load_worlds(WORLDS)

# A 10 m wide block across the start-goal line, the goal 12 m behind it: going round either side,
# the goal distance along the boundary rises (front face), falls (side and back face) and has its
# first local minimum on the back face, level with the goal (y = 0).
BLOCK = World(name="wide-block", start=Pose2D(0.0, 0.0, 0.0), goal=Point2D(20.0, 0.0),
              boundary=((-5.0, -15.0), (25.0, -15.0), (25.0, 15.0), (-5.0, 15.0)),
              obstacles=(PolygonObstacle(((5.0, -5.0), (8.0, -5.0), (8.0, 5.0), (5.0, 5.0))),))


def _feed(watch: LocalMinimumWatch, values: list[float]) -> list[int]:
    return [i for i, v in enumerate(values) if watch.update(v)]


def test_a_fall_then_a_rise_is_a_minimum_reported_once_the_rise_exceeds_the_hysteresis() -> None:
    watch = LocalMinimumWatch(0.01)
    values = [5.0, 4.0, 3.0, 2.5, 2.505, 2.52, 2.6, 3.0]
    assert _feed(watch, values) == [5]   # 2.52 is the first sample 0.01 above the low of 2.5


def test_a_rise_at_the_start_is_no_minimum() -> None:
    watch = LocalMinimumWatch(0.01)
    assert _feed(watch, [5.0, 5.5, 6.0, 6.5]) == []
    # ... and once it has fallen, the next rise is one.
    assert _feed(watch, [6.0, 5.0, 5.1]) == [2]


def test_jitter_below_the_hysteresis_makes_no_minimum() -> None:
    watch = LocalMinimumWatch(0.01)
    falling_with_jitter = [10.0 - 0.1 * i + (0.004 if i % 2 else 0.0) for i in range(50)]
    assert _feed(watch, falling_with_jitter) == []


def test_each_minimum_of_a_wavy_sequence_is_reported() -> None:
    watch = LocalMinimumWatch(0.01)
    wavy = [10.0 + math.cos(0.1 * i) for i in range(200)]   # minima at i = 31.4, 94.2, 157.1
    hits = _feed(watch, wavy)
    assert len(hits) == 3
    assert [round(h / (10 * math.pi)) for h in hits] == [1, 3, 5]


def _leave_point(result: EpisodeResult) -> tuple[float, float]:
    rows = result.trajectory
    for before, after in itertools.pairwise(rows):
        if before.mode.startswith("follow") and after.mode == "motion_to_goal":
            return after.x_m, after.y_m
    raise AssertionError("the run never left a boundary")


def test_distbug_paper_leaves_at_the_first_local_minimum_of_the_goal_distance(
        lidar_config: RoverConfig) -> None:
    result = run_episode(BLOCK, "distbug-paper", lidar_config)
    assert result.outcome == "reached", result.note
    x, y = _leave_point(result)
    assert x > 8.0, "left before passing the block"
    assert abs(y) < 0.5, f"left at y = {y:.2f}, not level with the goal"
    # Along the boundary up to the leave, the goal distance fell to its minimum just before it.
    follow = [r for r in result.trajectory if r.mode.startswith("follow")]
    d = [r.dist_to_goal_m for r in follow]
    low = min(range(len(d)), key=d.__getitem__)
    assert len(d) - low <= 10, "the leave came long after the minimum"
    assert d[-1] - d[low] < 0.01
    assert max(d[:low]) > d[low] + 1.0, "there was no descent before the minimum"


def test_kamon_rivlin_distbug_leaves_earlier_than_the_papers(lidar_config: RoverConfig) -> None:
    """The two readings differ where the brief says they do: the leave point."""
    kamon = run_episode(BLOCK, "distbug", lidar_config)
    assert kamon.outcome == "reached", kamon.note
    _, y = _leave_point(kamon)
    assert abs(y) > 2.0, f"distbug left level with the goal (y = {y:.2f})"
    paper = run_episode(BLOCK, "distbug-paper", lidar_config, record=False)
    assert paper.path_length_m > kamon.path_length_m


def _layout_cases() -> list[object]:
    """Every world with both layouts: make test one layout a world, taking turns, the other is
    beyond its budget (make test-rest, and .ci/run after make test)."""
    cases: list[object] = []
    for j, w in enumerate(SUITE):
        for k, layout in enumerate(("lidar72", "ardupilot8")):
            marks = [pytest.mark.beyond_budget] if k != j % 2 else []
            cases.append(pytest.param(w, layout, id=f"{w.name}-{layout}", marks=marks))
    return cases


@pytest.mark.slow
@pytest.mark.parametrize(("world", "layout"), _layout_cases())
def test_distbug_paper_never_touches_and_always_ends(world: World, layout: str,
                                                     lidar_config: RoverConfig,
                                                     ardupilot8_config: RoverConfig) -> None:
    """No collision and no timeout: the run ends with the planner's own verdict. Whether that
    verdict is right is measured in docs/benchmarks.md (the paper's rule has no progress
    guarantee, so it reports some reachable goals unreachable)."""
    config = lidar_config if layout == "lidar72" else ardupilot8_config
    result = run_episode(world, "distbug-paper", config, record=False)
    assert result.outcome in ("reached", "unreachable"), (result.outcome, result.note)
    assert result.min_clearance_m > 0.0
    if world.reachable is False:
        assert result.outcome == "unreachable"
