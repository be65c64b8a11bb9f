"""glibc's mmap threshold pinned by the service (rover_iba/allocator.py)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's allocator only")

# In a fresh interpreter: free an 8 MiB block (glibc then raises its dynamic threshold past it),
# then hold a touched 4 MiB one, and say how much the main heap ([heap] in smaps) grew meanwhile.
PROBE = """
import sys
import numpy as np
from rover_iba import allocator
pinned = allocator.pin_mmap_threshold() if sys.argv[1] == "pin" else False
def heap_kb():
    kb, name = 0, None
    for line in open("/proc/self/smaps"):
        p = line.split()
        if "-" in p[0] and not p[0].endswith(":"):
            name = p[5] if len(p) > 5 else ""
        elif p[0] == "Rss:" and name == "[heap]":
            kb += int(p[1])
    return kb
big = np.ones(1 << 20)      # 8 MiB
del big
before = heap_kb()
held = np.ones(1 << 19)     # 4 MiB
print(pinned, heap_kb() - before)
"""


def _probe(mode: str) -> tuple[bool, int]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("MALLOC_MMAP_THRESHOLD_", "GLIBC_TUNABLES")}
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, env=env,
                         check=True, timeout=60).stdout.split()
    return out[0] == "True", int(out[1])


def test_pinned_threshold_keeps_big_temporaries_off_the_heap() -> None:
    pinned, grew_kb = _probe("pin")
    assert pinned
    assert grew_kb < 1024, grew_kb           # the 4 MiB array was mmapped, not carved from the heap
    unpinned, grew_default_kb = _probe("default")
    assert not unpinned
    # glibc's own rule put the same array on the heap: the probe can tell the two apart
    assert grew_default_kb >= 3 * 1024, grew_default_kb


def test_a_users_own_threshold_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    from rover_iba import allocator
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "65536")
    assert allocator.user_chose() and not allocator.pin_mmap_threshold()
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_")
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.malloc.arena_max=2")
    assert not allocator.user_chose()
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.malloc.arena_max=2:glibc.malloc.mmap_threshold=131072")
    assert allocator.user_chose()
