"""Where the service's memory goes over a long run: ``ROVER_IBA_TRACEMALLOC=FILE``.

With the variable set, the service starts :mod:`tracemalloc` and, every ``INTERVAL_S`` of wall
time, writes to FILE the allocation sites that grew most since the first snapshot (taken one
interval in, after start-up), with the traced total. The soak (``sitl/rigs/soak.py``) sets it
and keeps the file with its report. Off by default: tracing costs CPU and memory itself.
"""

from __future__ import annotations

import asyncio
import os
import time
import tracemalloc
from pathlib import Path

ENV = "ROVER_IBA_TRACEMALLOC"
INTERVAL_S = 120.0
TOP = 25


def start() -> asyncio.Task[None] | None:
    """Start tracing when the environment asks for it; the task writing the reports, or None."""
    target = os.environ.get(ENV, "")
    if not target:
        return None
    tracemalloc.start(8)
    return asyncio.create_task(_report(Path(target)), name="tracemalloc")


def growth_report(base: tracemalloc.Snapshot, now: tracemalloc.Snapshot, elapsed_s: float) -> str:
    stats = now.compare_to(base, "traceback")
    traced, peak = tracemalloc.get_traced_memory()
    lines = [f"after {elapsed_s:.0f} s: traced {traced / 1e6:.1f} MB (peak {peak / 1e6:.1f} MB); "
             f"growth since the first snapshot, by allocation site:"]
    for st in stats[:TOP]:
        frames = " <- ".join(f"{f.filename.rsplit('/', 2)[-1]}:{f.lineno}" for f in st.traceback[:4])
        lines.append(f"{st.size_diff / 1e3:+10.1f} kB {st.count_diff:+8d} blocks  {frames}")
    return "\n".join(lines) + "\n"


async def _report(path: Path) -> None:
    t0 = time.monotonic()
    await asyncio.sleep(INTERVAL_S)
    filters = [tracemalloc.Filter(False, tracemalloc.__file__)]
    base = tracemalloc.take_snapshot().filter_traces(filters)
    while True:
        await asyncio.sleep(INTERVAL_S)
        now = tracemalloc.take_snapshot().filter_traces(filters)
        path.write_text(growth_report(base, now, time.monotonic() - t0), encoding="utf-8")
