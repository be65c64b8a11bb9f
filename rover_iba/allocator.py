"""Keep glibc's heap from ratcheting up under the planner's large numpy temporaries.

glibc serves an allocation above its mmap threshold (128 KiB to start with) by ``mmap`` and
gives it back to the OS when freed. But the threshold is dynamic: each time such a block is
freed, the threshold rises to its size (up to 32 MiB on 64-bit). The planner allocates
temporaries of a few MiB every tick (the carving's point-by-cone tests, the memory's grids and
shortest-path graph), so after the first ones the threshold sits above them and they come
from the main heap, which grows to their high-water mark and is then held by whatever small
block lands above it. In the soak (`/proc/PID/smaps`, seed 3, x5) the service's ``[heap]``
swung between 21 and 37 MB and rose over 12 minutes (docs/reliability.md has the pinned run).

Pinning the threshold (``mallopt(M_MMAP_THRESHOLD, n)``, which also turns the dynamic rule
off) at PIN_BYTES puts the multi-MiB temporaries back on ``mmap``, returned on free, while
everything smaller stays on the heap. Measured on this machine, 30 offline episodes in one
process: CPU 35.1 s with glibc's default, 36.1 s pinned at 1 MiB (39.5 s at 128 KiB, where
every mid-sized array pays for its own page faults); the heap's peak 22.5, 18.2 and 16.4 MB.

A user's own ``MALLOC_MMAP_THRESHOLD_`` (or the glibc tunable) wins; on a C library other than
glibc nothing is done.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os

log = logging.getLogger("rover_iba.allocator")

M_MMAP_THRESHOLD = -3          # <malloc.h>
PIN_BYTES = 1 << 20


def user_chose() -> bool:
    """The environment already sets the threshold (glibc reads both at start-up)."""
    return "MALLOC_MMAP_THRESHOLD_" in os.environ or \
        "glibc.malloc.mmap_threshold" in os.environ.get("GLIBC_TUNABLES", "")


def pin_mmap_threshold(n_bytes: int = PIN_BYTES) -> bool:
    """Pin glibc's mmap threshold; True if it was set here (False: not glibc, or the user set it)."""
    if user_chose():
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
        if not hasattr(libc, "gnu_get_libc_version"):   # mallopt's parameter numbers are glibc's
            return False
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    ok = bool(mallopt(M_MMAP_THRESHOLD, n_bytes))
    if not ok:
        log.warning("mallopt(M_MMAP_THRESHOLD, %d) refused: the heap may grow with the planner's temporaries",
                    n_bytes)
    return ok
