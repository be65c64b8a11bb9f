"""Shared fixtures: the repository paths and the default configuration."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

from rover_iba.config import RoverConfig, load_rover_config

ROOT = Path(__file__).resolve().parent.parent
WORLDS = ROOT / "configs" / "worlds"
ROVER_TOML = ROOT / "configs" / "rover.toml"
CAR_TOML = ROOT / "configs" / "rover-car.toml"
LIDAR72 = ROOT / "configs" / "sensors" / "lidar72.toml"
ARDUPILOT8 = ROOT / "configs" / "sensors" / "ardupilot8.toml"


@pytest.fixture(scope="session")
def lidar_config() -> RoverConfig:
    return load_rover_config(ROVER_TOML, LIDAR72)


@pytest.fixture(scope="session")
def ardupilot8_config() -> RoverConfig:
    return load_rover_config(ROVER_TOML, ARDUPILOT8)


@pytest.fixture(autouse=True)
def _root_logging_restored() -> Iterator[None]:
    """The CLI called in-process sets the root logger's handler to the sys.stderr pytest captured
    for that test; later tests' log records would go to that closed stream ("Logging error")."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The known misses (tests/known_misses.py): skipped, or xfail with ROVER_IBA_KNOWN_MISSES=1."""
    from tests.known_misses import apply
    for item in items:
        apply(item)
