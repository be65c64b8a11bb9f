"""A fixed-size ring of float samples, its memory taken once when it is made.

The service keeps an hour of range-to-setpoint latencies for its statistics. A deque of Python
floats grows by about 32 bytes a sample until it is full (2.3 MB for an hour at 20 Hz), which
a long run's memory figure then cannot tell from a leak; this ring is one numpy array from the
start.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


class SampleRing:
    """The last ``capacity`` values appended (oldest dropped first)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        # written through at once: zeros from calloc would be committed page by page as it fills
        self._buf: npt.NDArray[np.float64] = np.full(capacity, np.nan, dtype=np.float64)
        self._next = 0
        self._count = 0

    def append(self, value: float) -> None:
        self._buf[self._next] = value
        self._next = (self._next + 1) % len(self._buf)
        self._count = min(self._count + 1, len(self._buf))

    def __len__(self) -> int:
        return self._count

    def values(self) -> npt.NDArray[np.float64]:
        """The kept samples, oldest first (a copy)."""
        if self._count < len(self._buf):
            return self._buf[:self._count].copy()
        return np.concatenate((self._buf[self._next:], self._buf[:self._next]))
