"""Measured misses that cost make test minutes and can show nothing new until the code changes.

``known_miss(reason)`` marks such a case: skipped in ``make test`` with the measured figure as
the reason (so it is in every run's summary), and run as xfail (strict=False) when
``ROVER_IBA_KNOWN_MISSES=1``, which ``make known-misses`` (all of them) and ``make ardupilot-e2e``
set. Each one is written up in docs/ (the reason says where).
"""

from __future__ import annotations

import os

import pytest

ENV = "ROVER_IBA_KNOWN_MISSES"


def running() -> bool:
    return os.environ.get(ENV) == "1"


def known_miss(reason: str) -> pytest.MarkDecorator:
    if running():
        return pytest.mark.xfail(strict=False, reason=reason)
    return pytest.mark.skip(reason=f"known miss: {reason}; {ENV}=1 runs it")
