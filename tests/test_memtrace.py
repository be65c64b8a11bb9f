"""The soak's memory tracer (rover_iba/memtrace.py): off unless asked, and its report names
the growth and sets it beside the resident set."""

from __future__ import annotations

import asyncio
import math
import tracemalloc
from pathlib import Path

import pytest

from rover_iba import memtrace


def test_resident_set_is_read_from_proc() -> None:
    before = memtrace.resident_mb()
    assert math.isfinite(before) and before > 1.0
    block = bytearray(64 * 1024 * 1024)
    for i in range(0, len(block), 4096):   # touch every page: resident, not only reserved
        block[i] = 1
    assert memtrace.resident_mb() >= before + 50.0
    del block


def test_tracing_is_off_without_the_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(memtrace.ENV, raising=False)
    assert memtrace.start() is None
    assert not tracemalloc.is_tracing()


def test_the_growth_report_names_the_site_that_grew() -> None:
    tracemalloc.start(2)
    try:
        base = tracemalloc.take_snapshot()
        kept = [bytes(1000) + bytes([i % 256]) for i in range(2000)]
        now = tracemalloc.take_snapshot()
        report = memtrace.growth_report(base, now, 60.0)
    finally:
        tracemalloc.stop()
    assert report.startswith("after 60 s: traced")
    first_site = report.splitlines()[1]
    assert "test_memtrace.py" in first_site and float(first_site.split()[0]) >= 2000.0   # kB
    assert len(kept) == 2000


def test_the_report_file_keeps_a_history_beside_the_resident_set(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "memory.txt"
    monkeypatch.setattr(memtrace, "INTERVAL_S", 0.05)
    monkeypatch.setenv(memtrace.ENV, str(out))
    monkeypatch.setenv(memtrace.FRAMES_ENV, "not a number")   # falls back, never fails the service

    async def go() -> None:
        task = memtrace.start()
        assert task is not None and tracemalloc.is_tracing()
        for _ in range(200):
            await asyncio.sleep(0.02)
            if out.exists() and out.read_text().count("resident") >= 2:
                break
        task.cancel()
    try:
        asyncio.run(go())
    finally:
        tracemalloc.stop()
    history = [line for line in out.read_text().splitlines() if "resident" in line]
    assert len(history) >= 2
    assert all("traced" in line and "blocked the loop" in line for line in history)
    assert "growth since the first snapshot" in out.read_text()


def test_the_soak_trend_reads_a_steady_rise_and_ignores_one_swing() -> None:
    from sitl.rigs.soak import rss_trend
    flat = [(10.0 * i, 80_000 + (9_000 if i % 7 == 0 else 0)) for i in range(120)]   # swings, no rise
    t = rss_trend(flat)
    assert t["median_growth_pct"] == 0.0 and abs(t["slope_mb_per_min"]) < 0.2
    rising = [(10.0 * i, 80_000 + 100 * i) for i in range(120)]   # 100 kB per 10 s: 0.586 MB a minute
    r = rss_trend(rising)
    assert r["slope_mb_per_min"] == pytest.approx(0.586, abs=0.001)
    assert r["median_growth_pct"] == pytest.approx(100.0 * (80_000 + 100 * 114 - 80_000 - 100 * 18) / 81_800, abs=0.1)
    assert rss_trend(rising[:10]) == {}
