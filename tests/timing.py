"""How fast the end-to-end layer may run simulated time on this machine, right now.

A test whose timing is part of what it tests (a SITL and a service as processes, each pacing
itself by the wall clock) must not ask for more simulated seconds per wall second than the
machine can give: on a shared CI machine another job may hold the cores, and a test that starts
several rovers at once is load of its own. :func:`speedup_for` is called when the test starts
(never at import: collection can be minutes before the test runs). It measures the share of a
core this process gets while it spins for a moment (1.0 on an idle machine, about 2/3 with two
CPU-bound processes beside it on two cores), and keeps the test's own demand, ``runs`` rovers
of about ``COST_PER_X`` of a core each per unit of speed-up, within ``BUDGET`` of the cores that
share leaves. The runs then check the real-time factor they actually got (the SITLs report it)
instead of assuming it.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable

FLOOR = 1.5
COST_PER_X = 0.06   # cores one rover (SITL + service) takes per x1 of speed-up, measured here:
                    # 15.9 CPU-s in 26.5 s at x10 (clutter, lidar at 20 Hz; /proc stat, 2026-12-16)
BUDGET = 0.6        # of the available cores the test's own rovers may take
MACHINE_BUDGET = 0.9  # of the cores the rovers of all pytest workers together may take (the rest is
                      # for the test processes, their relays and the OS)


def cpu_share(seconds: float = 0.3) -> float:
    """CPU time this process got over wall time while it tried to use a whole core."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    x = 0
    while time.perf_counter() - wall0 < seconds:
        x += 1
    return min(1.0, (time.process_time() - cpu0) / max(time.perf_counter() - wall0, 1e-9))


def workers() -> int:
    """How many pytest-xdist workers share the machine (1 without xdist): each gets its part
    of the budget, since the other workers' tests may be starting rovers at the same moment."""
    try:
        return max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    except ValueError:
        return 1


def speedup_for(nominal: float, runs: int = 1, cost_per_x: float = COST_PER_X, floor: float = FLOOR) -> float:
    """The nominal speed-up, scaled by the share of a core available now and capped so that
    ``runs`` rovers at once (in each of the pytest workers) stay within the budget of the cores
    left (at least ``floor``)."""
    share = cpu_share()
    cores = (os.cpu_count() or 1) * share
    budget = min(BUDGET, MACHINE_BUDGET / workers())
    cap = budget * cores / (max(1, runs) * cost_per_x)
    return max(floor, round(min(nominal * share, cap), 1))


def measured_once(nominal: float, runs: int = 1) -> Callable[[], float]:
    """A module's speed-up: :func:`speedup_for` measured when the module's first test asks for
    it (not at import: collection is earlier), then the same for the module's other tests."""
    @functools.cache
    def speedup() -> float:
        return speedup_for(nominal, runs=runs)
    return speedup


def wall_limit_s(sim_s: float, speedup: float, slack: float = 2.0, floor_s: float = 60.0) -> float:
    """A wall-clock limit for a wait of up to ``sim_s`` simulated seconds at the ``speedup`` asked:
    ``slack`` times what it takes at that speed (a loaded machine runs the SITL below what was
    asked), at least ``floor_s``. A bound on how long a failing test hangs, not a measurement."""
    return max(floor_s, slack * sim_s / max(speedup, 1e-6))
