"""The API's connections, made once per app: settings, the object store (opened lazily, so the app starts
and ``/readyz`` can say what is wrong while the store is down), Redis, the job queue, the metrics and the
admitter (``dexfactory.jobs.admission``) that the app's lifespan runs."""

from __future__ import annotations

import threading

from dexfactory.jobs.admission import Admitter
from dexfactory.jobs.queue import JobQueue
from dexfactory.settings import Settings
from dexfactory.storage.base import ObjectStore
from redis import Redis

from services.api.metrics import ApiMetrics


class ServiceContext:
    def __init__(self, settings: Settings, store: ObjectStore | None = None) -> None:
        self.settings = settings
        # Pooled: the API serves requests from a thread pool.
        self.redis = Redis.from_url(settings.redis_url, socket_timeout=5, socket_connect_timeout=2)
        self.queue = JobQueue(self.redis, settings)
        self.metrics = ApiMetrics(self.queue)
        self._store = store
        self._lock = threading.Lock()
        self.admitter = Admitter(self.redis, lambda: self.store, self.queue, settings)

    @property
    def store(self) -> ObjectStore:
        if self._store is None:
            with self._lock:
                if self._store is None:
                    self._store = self.settings.open_store()
        return self._store

    def close(self) -> None:
        self.admitter.stop()
        self.redis.close()
