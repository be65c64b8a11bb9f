"""How fast the end-to-end layer may run simulated time on this machine, right now.

A test whose timing is part of what it tests (a SITL and a service as processes, each pacing
itself by the wall clock) must not ask for more simulated seconds per wall second than the
machine can give: on a shared CI machine another job may hold the cores. :func:`speedup_for`
measures the share of a core this process gets while it spins for a moment (1.0 on an idle
machine, about 2/3 with two CPU-bound processes beside it on two cores) and scales the nominal
speed-up by it. The runs then check the real-time factor they actually got (the SITLs report
it) instead of assuming it.
"""

from __future__ import annotations

import time

FLOOR = 2.0


def cpu_share(seconds: float = 0.3) -> float:
    """CPU time this process got over wall time while it tried to use a whole core."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    x = 0
    while time.perf_counter() - wall0 < seconds:
        x += 1
    return min(1.0, (time.process_time() - cpu0) / max(time.perf_counter() - wall0, 1e-9))


def speedup_for(nominal: float, floor: float = FLOOR) -> float:
    """The nominal speed-up scaled by the share of a core available now (at least ``floor``)."""
    return max(floor, min(nominal, round(nominal * cpu_share(), 1)))
