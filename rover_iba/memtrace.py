"""Where the service's memory goes over a long run: ``ROVER_IBA_TRACEMALLOC=FILE``.

With the variable set, the service starts :mod:`tracemalloc` and, every ``INTERVAL_S`` of wall
time, writes to FILE the traced total beside the process's resident set for every interval so
far (Python's heap against what the OS sees: a resident set that grows while the traced total
does not is the allocator's, not a Python object's), then the allocation sites that grew most
since the first snapshot (taken one interval in, after start-up). ``ROVER_IBA_TRACEMALLOC_FRAMES``
(default 8; the soak sets 1) is how deep each allocation's traceback goes: every frame costs time
on every allocation. The snapshots themselves are not traced but are resident, and a report
blocks the loop while it compares them (its history line says how long): with tracing on, the
resident figures are not the service's own. The soak (``sitl/rigs/soak.py``) sets it
and keeps the file with its report. Off by default: tracing costs CPU and memory itself.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
import tracemalloc
from pathlib import Path

log = logging.getLogger("rover_iba.memtrace")
ENV = "ROVER_IBA_TRACEMALLOC"
FRAMES_ENV = "ROVER_IBA_TRACEMALLOC_FRAMES"
INTERVAL_S = 120.0
TOP = 25


def start() -> asyncio.Task[None] | None:
    """Start tracing when the environment asks for it; the task writing the reports, or None."""
    target = os.environ.get(ENV, "")
    if not target:
        return None
    try:
        frames = max(1, min(int(os.environ.get(FRAMES_ENV, "8")), 64))
    except ValueError:
        frames = 8
    tracemalloc.start(frames)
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
    history: list[str] = []
    while True:
        await asyncio.sleep(INTERVAL_S)
        t_report = time.monotonic()
        now = tracemalloc.take_snapshot().filter_traces(filters)
        report = growth_report(base, now, t_report - t0)
        took_s = time.monotonic() - t_report   # the loop was blocked this long (a service stall)
        traced_mb, own_mb = tracemalloc.get_traced_memory()[0] / 1e6, tracemalloc.get_tracemalloc_memory() / 1e6
        history.append(f"after {t_report - t0:6.0f} s: traced {traced_mb:7.1f} MB in {len(now.traces)} blocks, "
                       f"tracemalloc's own {own_mb:6.1f} MB, resident {resident_mb():7.1f} MB; "
                       f"this report blocked the loop {took_s:.2f} s")
        del now
        try:
            path.write_text("\n".join(history) + "\n\n" + report, encoding="utf-8")
        except OSError as exc:
            tracemalloc.stop()
            log.warning("memory trace stopped: cannot write %s: %s", path, exc)
            return


def resident_kb(pid: int | str = "self") -> int | None:
    """A process's resident set (VmRSS, /proc/PID/status) in kB; None where there is none."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text(encoding="utf-8").splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def resident_mb() -> float:
    """This process's resident set in MB; NaN where there is none."""
    kb = resident_kb()
    return float("nan") if kb is None else kb / 1e3
