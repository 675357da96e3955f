"""The API's connections, made once per app: settings, Redis, the object store (opened on first use, so the
app starts and ``/readyz`` can say what is wrong while the store is down), the queues and the metrics."""

from __future__ import annotations

import threading
from functools import cached_property

from dexfactory.jobs.lifecycle import Jobs
from dexfactory.jobs.queue import JobQueue
from dexfactory.settings import Settings
from dexfactory.storage.base import ObjectStore
from redis import Redis

from services.api.metrics import ApiMetrics


class ServiceContext:
    def __init__(self, settings: Settings, store: ObjectStore | None = None) -> None:
        self.settings = settings
        self.redis = Redis.from_url(settings.redis_url, socket_timeout=5, socket_connect_timeout=2)
        self.queue = JobQueue(self.redis, settings)
        self.metrics = ApiMetrics(self.queue)
        self._store = store
        self._lock = threading.Lock()

    @property
    def store(self) -> ObjectStore:
        with self._lock:
            if self._store is None:
                self._store = self.settings.open_store()
        return self._store

    @cached_property
    def jobs(self) -> Jobs:
        return Jobs(self.redis, self.store, self.queue, self.settings)

    def close(self) -> None:
        self.redis.close()
