"""Measured misses that cost make test minutes and can show nothing new until the code changes.

``known_miss(reason)`` marks such a case (a ``known_miss`` mark that conftest applies): skipped in
``make test`` with the measured figure as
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
    """The ``known_miss`` mark; conftest turns it into a skip or an xfail (:func:`apply`)."""
    return pytest.mark.known_miss(reason=reason)


def apply(item: pytest.Item) -> None:
    mark = item.get_closest_marker("known_miss")
    if mark is None:
        return
    reason = f"known miss: {mark.kwargs.get('reason') or (mark.args[0] if mark.args else '')}"
    item.add_marker(pytest.mark.xfail(strict=False, reason=reason) if running() else
                    pytest.mark.skip(reason=f"{reason}; {ENV}=1 runs it"))
