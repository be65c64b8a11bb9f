"""The end-to-end layer's speed-up rule (tests/timing.py), with the machine's share stubbed."""

from __future__ import annotations

import pytest

from tests import timing


@pytest.fixture
def machine(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    monkeypatch.setattr(timing.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(timing, "cpu_share", lambda seconds=0.3: 1.0)
    monkeypatch.delenv("PYTEST_XDIST_WORKER_COUNT", raising=False)
    return monkeypatch


def test_an_idle_machine_gives_the_nominal_speedup_to_one_rover(machine: pytest.MonkeyPatch) -> None:
    assert timing.speedup_for(5.0) == 5.0


def test_the_share_scales_it_and_the_floor_holds(machine: pytest.MonkeyPatch) -> None:
    machine.setattr(timing, "cpu_share", lambda seconds=0.3: 2 / 3)
    assert timing.speedup_for(6.0) == 4.0
    machine.setattr(timing, "cpu_share", lambda seconds=0.3: 0.05)
    assert timing.speedup_for(6.0) == timing.FLOOR


def test_more_rovers_and_more_workers_lower_the_cap(machine: pytest.MonkeyPatch) -> None:
    one = timing.speedup_for(20.0, runs=3)                  # 0.6 x 2 cores / (3 x 0.06) = 6.7
    assert one == pytest.approx(6.7)
    machine.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    two = timing.speedup_for(20.0, runs=3)                  # 0.45 each: 5.0
    assert two == pytest.approx(5.0) and two < one
    machine.setenv("PYTEST_XDIST_WORKER_COUNT", "junk")
    assert timing.speedup_for(20.0, runs=3) == one


def test_a_module_measures_once_when_first_asked(machine: pytest.MonkeyPatch) -> None:
    calls: list[float] = []
    machine.setattr(timing, "cpu_share", lambda seconds=0.3: calls.append(1.0) or 1.0)
    speedup = timing.measured_once(4.0)
    assert calls == []                                      # not at definition (import) time
    assert speedup() == 4.0 and speedup() == 4.0
    assert len(calls) == 1
