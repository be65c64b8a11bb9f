"""What waits to be sent to one page: the latest of each rover's state, scan, online flag and
status replaces an unsent older one; events and replies queue in order. Sans-IO.

A page that reads slowly (a phone on a bad link, a background tab) therefore costs at most one
pending message per rover and kind plus a bounded queue, never a backlog that grows with time;
when even the queue overflows, the page is sent a fresh snapshot instead (``resync``) and the
dropped items are counted.
"""

from __future__ import annotations

import itertools
from collections import OrderedDict

CONFLATED = ("state", "scan", "online", "status", "drops", "broker")
MAX_QUEUED = 500


class Outbox:
    def __init__(self, max_queued: int = MAX_QUEUED) -> None:
        self.max_queued = max_queued
        self._items: OrderedDict[tuple[str, str] | int, str] = OrderedDict()
        self._queued = 0
        self._seq = itertools.count()
        self.dropped = 0
        self.resync = False

    def put(self, kind: str, rover: str, item_json: str) -> None:
        """One item, already JSON. ``kind`` in CONFLATED: replaces the unsent one of that rover."""
        if self.resync:
            self.dropped += 1
            return
        if kind in CONFLATED:
            key: tuple[str, str] | int = (kind, rover)
            self._items.pop(key, None)
        else:
            if self._queued >= self.max_queued:
                self.dropped += len(self._items) + 1
                self._items.clear()
                self._queued = 0
                self.resync = True
                return
            key = next(self._seq)
            self._queued += 1
        self._items[key] = item_json

    def __len__(self) -> int:
        return len(self._items)

    def take(self) -> tuple[list[str], bool]:
        """Everything pending, oldest first, and whether the page needs a snapshot instead."""
        items, resync = list(self._items.values()), self.resync
        self._items.clear()
        self._queued = 0
        self.resync = False
        return items, resync
