"""The API's connections, made once per app: settings, Redis, the object store (opened on first use, so the
app starts and ``/readyz`` can say what is wrong while the store is down), the queues, the metrics and the
API keys' digests."""

from __future__ import annotations

import threading
from functools import cached_property
from typing import TypeVar

from dexfactory.jobs.lifecycle import Jobs
from dexfactory.jobs.queue import JobQueue
from dexfactory.jobs.run_service import RunService, RunType
from dexfactory.settings import Settings
from dexfactory.storage.base import ObjectStore
from dexfactory.storage.s3 import S3Store
from pydantic import BaseModel
from redis import Redis

from services.api.metrics import ApiMetrics
from services.tasks import TASKS

R = TypeVar("R", bound=BaseModel)


class ServiceContext:
    def __init__(self, settings: Settings, store: ObjectStore | None = None) -> None:
        self.settings = settings
        self.redis = Redis.from_url(settings.redis_url, socket_timeout=5, socket_connect_timeout=2)
        self.queue = JobQueue(self.redis, settings, TASKS)
        self.metrics = ApiMetrics(self.queue)
        self._store = store
        self._lock = threading.Lock()
        #: (SHA-256 digest of a key, its tenant): what a presented key's digest is compared with.
        self.api_key_digests = [(bytes.fromhex(h.removeprefix("sha256:")), t) for h, t in settings.api_keys.items()]

    @property
    def store(self) -> ObjectStore:
        with self._lock:
            if self._store is None:
                self._store = self.settings.open_store()
        return self._store

    @cached_property
    def jobs(self) -> Jobs:
        return Jobs(self.redis, self.store, self.queue, self.settings)

    def runs(self, run_type: RunType[R]) -> RunService[R]:
        """The service for runs of ``run_type`` (trainings, BC runs, evaluations)."""
        return RunService(run_type, self.store, self.redis, self.queue, self.settings)

    @cached_property
    def presigner(self) -> ObjectStore:
        """The store presigned URLs are signed by: with ``s3_presign_*`` credentials (read-only, scoped to the
        bucket) where they are set, else the store itself."""
        scoped = self.settings.presign_s3_settings()
        return self.store if scoped is None else S3Store(scoped, create_bucket=False)

    def close(self) -> None:
        self.redis.close()
