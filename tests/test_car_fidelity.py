"""The bundled SITL's car against a recording of ArduPilot's own SITL car (``--model rover``).

``tests/fixtures/ardupilot-rover-car-steering.json`` is what ``sitl/rigs/car_steering_script.py``
recorded on the genuine ArduRover 4.7 SITL (``python -m sitl.rigs.record_car_steering``): for a
speed + turn-rate target (type_mask 1479), the steady-state forward speed and turn rate. Here the
same script drives the bundled SITL with ``configs/rover-car.toml`` in this process, lock-stepped
(simulated time only), and each segment is held to the recording.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from sitl.rigs.record_car_steering import record_bundled_car

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "ardupilot-rover-car-steering.json"
RATE_TOLERANCE = 0.15       # of the genuine turn rate ...
RATE_FLOOR_RADPS = 0.02     # ... or this, whichever is larger
SPEED_TOLERANCE_MPS = 0.03


@pytest.fixture(scope="module")
def recorded() -> dict[str, Any]:
    return dict(json.loads(FIXTURE.read_text(encoding="utf-8")))


@pytest.fixture(scope="module")
def bundled() -> dict[str, Any]:
    return record_bundled_car()


def test_the_recording_is_of_ardupilots_car(recorded: dict[str, Any]) -> None:
    assert recorded["header"]["what"] == "genuine ArduRover SITL, car model"
    assert "--model" in recorded["header"]["command"]
    assert recorded["header"]["command"][recorded["header"]["command"].index("--model") + 1] == "rover"
    segments = {s["label"]: s for s in recorded["turn_rate"]}
    # what the planners rely on, as measured: no turn at rest, reverse honoured, the lock
    assert abs(segments["at rest, turn 0.5"]["yaw_rate_radps"]) < 0.01
    assert segments["-0.3 m/s, turn -1.0"]["speed_mps"] < -0.25
    assert segments["-0.3 m/s, turn -1.0"]["yaw_rate_radps"] < -0.2
    assert segments["1.0 m/s, turn 2.0"]["turn_radius_m"] == pytest.approx(0.9, abs=0.05)


def test_bundled_car_turns_as_ardupilots_did(recorded: dict[str, Any], bundled: dict[str, Any]) -> None:
    assert len(bundled["turn_rate"]) == len(recorded["turn_rate"]) >= 9
    problems = []
    for g, b in zip(recorded["turn_rate"], bundled["turn_rate"], strict=True):
        assert g["label"] == b["label"]
        tol = max(RATE_FLOOR_RADPS, RATE_TOLERANCE * abs(g["yaw_rate_radps"]))
        if abs(b["yaw_rate_radps"] - g["yaw_rate_radps"]) > tol:
            problems.append(f"{g['label']}: turn rate {b['yaw_rate_radps']} vs genuine {g['yaw_rate_radps']}")
        if abs(b["speed_mps"] - g["speed_mps"]) > SPEED_TOLERANCE_MPS:
            problems.append(f"{g['label']}: speed {b['speed_mps']} vs genuine {g['speed_mps']}")
    assert not problems, "\n".join(problems)


def test_bundled_car_takes_a_heading_target_as_ardupilots_did(recorded: dict[str, Any],
                                                               bundled: dict[str, Any]) -> None:
    """Speed + heading (2503): a car keeps moving and turns at the lock (no pivot)."""
    g, b = recorded["heading"]["reached_within_5deg_after_s"], bundled["heading"]["reached_within_5deg_after_s"]
    assert g is not None and b is not None
    assert abs(b - g) <= 1.0
