"""Where the rover keeps less than its preferred margin, said in the log (rover_iba/squeeze_log.py)."""

from __future__ import annotations

import math
from typing import Any

import pytest

import rover_iba.bench.runner as runner
from rover_iba.config import RoverConfig
from rover_iba.squeeze_log import SAY_AFTER_S, SqueezeLog
from rover_iba.types import Observation, Pose2D, VelocityCommand
from rover_iba.world import load_world

from .conftest import WORLDS

HERE = Pose2D(9.4, 6.2, 0.0)


def test_a_flicker_is_not_said_and_a_squeeze_is_said_once_with_its_end() -> None:
    log = SqueezeLog(0.45, 0.08)
    said = [log.update(0.1 * k, k in (1, 2, 3), HERE, 0.5) for k in range(10)]   # 0.3 s on
    assert said == [None] * 10
    said = [log.update(10.0 + 0.1 * k, k < 25, HERE, 0.6 - 0.01 * k) for k in range(30)]   # 2.5 s on
    lines = [(k, s) for k, s in enumerate(said) if s is not None]
    assert [k for k, _ in lines] == [round(SAY_AFTER_S / 0.1), 25]
    assert lines[0][1].startswith("squeezing at N9.4 E6.2") and "at least 0.08 m" in lines[0][1]
    assert "after 2.5 s, nearest range 0.36 m" in lines[1][1] and "(0.45 m) again" in lines[1][1]


def test_a_reset_forgets_a_squeeze_in_progress() -> None:
    log = SqueezeLog(0.45, 0.08)
    assert [log.update(0.1 * k, True, HERE, None) for k in range(5)] == [None] * 5
    log.reset()   # a new goal
    assert log.update(0.6, True, HERE, None) is None and log.update(1.2, True, HERE, None) is None
    assert log.update(1.7, True, HERE, None) is not None
    assert "nearest" not in (log.update(1.8, False, HERE, None) or "nearest")


def test_iba_squeezes_through_the_narrow_doorway_and_says_so(lidar_config: RoverConfig,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """The planner's flag offline: the 1 m door (x 10-10.3 m, y 6-7 m) is passed squeezing for
    longer than SAY_AFTER_S, and every squeeze said starts by it (none along the long wall)."""
    world = load_world(WORLDS / "narrow-doorway.toml")
    seen: list[tuple[float, Pose2D, VelocityCommand]] = []
    make = runner.make_planner

    def recording(*args: Any, **kwargs: Any) -> Any:
        planner = make(*args, **kwargs)
        step = planner.step

        def watched(obs: Observation) -> VelocityCommand:
            cmd = step(obs)
            seen.append((obs.t_s, obs.pose, cmd))
            return cmd

        planner.step = watched   # type: ignore[method-assign]
        return planner

    monkeypatch.setattr(runner, "make_planner", recording)
    result = runner.run_episode(world, "iba", lidar_config, record=False)
    assert result.outcome == "reached"
    log = SqueezeLog(0.45, 0.08)
    said = [(pose, line) for t, pose, cmd in seen if (line := log.update(t, cmd.squeezing, pose, None))]
    starts = [pose for pose, line in said if line.startswith("squeezing")]
    assert starts, "no squeeze lasted a second"
    assert all(math.hypot(p.x_m - 10.15, p.y_m - 6.5) < 1.5 for p in starts), starts
