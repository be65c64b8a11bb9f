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
PREFIX = "known miss: "   # every such mark's reason starts so; conftest tags the test ``known_miss``


def running() -> bool:
    return os.environ.get(ENV) == "1"


def known_miss(reason: str) -> pytest.MarkDecorator:
    if running():
        return pytest.mark.xfail(strict=False, reason=PREFIX + reason)
    return pytest.mark.skip(reason=f"{PREFIX}{reason}; {ENV}=1 runs it")


def is_known_miss(marks: list[pytest.Mark]) -> bool:
    return any(m.name in ("skip", "xfail") and str(m.kwargs.get("reason", "")).startswith(PREFIX) for m in marks)
