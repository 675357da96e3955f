"""A small least-recently-used cache (compiled scenes, decoded episodes, a worker's simulations)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Generic, TypeVar

K = TypeVar("K")
V = TypeVar("V")


class LRUCache(Generic[K, V]):
    """At most ``size`` entries; the least recently used falls out, handed to ``on_evict`` to release it
    (a renderer's GL context, say). Thread-safe: the API's threads share some."""

    def __init__(self, size: int, on_evict: Callable[[V], None] | None = None) -> None:
        self.size, self.on_evict, self._items = size, on_evict, OrderedDict[K, V]()
        self._lock = threading.Lock()

    def __getstate__(self) -> dict[str, object]:  # pickled without its lock (a preloaded ObjectLibrary is)
        return {k: v for k, v in self.__dict__.items() if k != "_lock"}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key: K) -> V | None:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
            return self._items.get(key)

    def put(self, key: K, value: V) -> V:
        with self._lock:
            replaced = self._items.get(key)
            self._items[key] = value
            self._items.move_to_end(key)
            evicted = [] if replaced is None or replaced is value else [replaced]
            while len(self._items) > self.size:
                evicted.append(self._items.popitem(last=False)[1])
        if self.on_evict is not None:
            for item in evicted:
                self.on_evict(item)
        return value
