"""The queue between a connection's reader thread and its consumer, latest-reading-wins per device.

Messages wait in arrival order. For a device named in ``latest`` (a tracker stream) at most one
message waits: a newer reading of that device (a tracker period later) replaces the waiting one,
which is dropped and counted in ``superseded``, so a consumer slower than the tracker reads the
newest reading and never a backlog. Other messages are kept until ``maxlen`` wait, then the
oldest is dropped and counted in ``overflowed``. Waiting is on a condition variable: the
consumer wakes when a message is put, never by polling.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Collection

from needle_ompl.live.codec import Received


class Inbox:
    def __init__(self, latest: Collection[str] = (), maxlen: int = 1024) -> None:
        self.latest = frozenset(latest)
        self.maxlen = maxlen
        self.superseded = 0
        self.overflowed = 0
        self._items: deque[Received] = deque()
        self._waiting_latest: dict[str, Received] = {}
        self._ready = threading.Condition()
        self._closed = False

    def __len__(self) -> int:
        return len(self._items)

    def put(self, item: Received) -> None:
        device = item.header.device
        with self._ready:
            if device in self.latest:
                older = self._waiting_latest.pop(device, None)
                if older is not None:
                    self._items.remove(older)
                    self.superseded += 1
                self._waiting_latest[device] = item
            elif len(self._items) >= self.maxlen:
                self._drop_oldest()
            self._items.append(item)
            self._ready.notify()

    def _drop_oldest(self) -> None:
        dropped = self._items.popleft()
        if self._waiting_latest.get(dropped.header.device) is dropped:
            del self._waiting_latest[dropped.header.device]
        self.overflowed += 1

    def get(self, timeout: float | None) -> Received | None:
        """The oldest waiting message, waiting up to ``timeout`` s (None: until one comes or the
        inbox is closed); None when none came."""
        with self._ready:
            if not self._ready.wait_for(lambda: self._items or self._closed, timeout) or not self._items:
                return None
            item = self._items.popleft()
            if self._waiting_latest.get(item.header.device) is item:
                del self._waiting_latest[item.header.device]
            return item

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Wake every waiting consumer; later gets return what is left, then None at once."""
        with self._ready:
            self._closed = True
            self._ready.notify_all()
