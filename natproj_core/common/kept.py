"""A small cache for values built from objects that are known by identity (hulls, QP
structures): the latest entries are kept, each with the objects its key names."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any, Generic, TypeVar

V = TypeVar("V")


class KeptByIdentity(Generic[V]):
    """At most `size` values, the least recently used dropped first. An entry keeps the objects
    whose ids its key holds, so that those ids stay theirs while it is kept. Safe across threads:
    two that miss at once both build, and the value is the same either way."""

    def __init__(self, size: int):
        self.size = size
        self._entries: OrderedDict[Hashable, tuple[V, Any]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable, keep: Any, build: Callable[[], V]) -> V:
        with self._lock:
            if key in self._entries:
                self._entries.move_to_end(key)
                return self._entries[key][0]
        value = build()
        with self._lock:
            self._entries[key] = (value, keep)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return value
