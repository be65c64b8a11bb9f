"""The service's clock: monotonic seconds, optionally scaled to match a sped-up simulator.

A real rover runs in real time (scale 1). Against the bundled SITL at ``--speedup K`` the
service runs its clock K times faster too, so rates, ages and timeouts all stay in the
simulator's seconds; the scale is never more than a test convenience.
"""

from __future__ import annotations

import asyncio
import time

REPLY_FLOOR_S = 0.5


class Clock:
    def __init__(self, scale: float = 1.0) -> None:
        if not 0 < scale <= 1000:
            raise ValueError(f"clock scale must be in (0, 1000], got {scale}")
        self.scale = scale
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.scale

    def at(self, monotonic_s: float) -> float:
        """This clock's reading at an instant of time.monotonic() (a datagram's arrival)."""
        return (monotonic_s - self._t0) * self.scale

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self.scale)

    def wall(self, seconds: float) -> float:
        """Wall-clock seconds for a span of clock seconds (for asyncio timeouts)."""
        return seconds / self.scale

    def reply_timeout(self, seconds: float) -> float:
        """Wall-clock seconds to wait for a reply (a COMMAND_ACK, a mission item): the clock's span,
        but never less than REPLY_FLOOR_S. A sped-up clock would otherwise give a loaded machine
        a tenth of a second to schedule two processes and move a frame between them; the floor
        changes nothing at scale 1, where every such wait is longer."""
        return max(seconds / self.scale, REPLY_FLOOR_S)
