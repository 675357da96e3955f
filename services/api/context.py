"""The API's connections, made once per app: settings, the object store (opened lazily, so the app starts
and ``/readyz`` can say what is wrong while the store is down), Redis, the job queue, the metrics and the
admitter (``dexfactory.jobs.admission``) that the app's lifespan runs."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import anyio.to_thread
from dexfactory.jobs.admission import EPOCH, Admitter, staged_key
from dexfactory.jobs.batched_eval import BatchedEval
from dexfactory.jobs.progress import ShardState, ended_key, parse_shard_states, shards_key
from dexfactory.jobs.queue import JobQueue
from dexfactory.jobs.record import TERMINAL_STATES, JobRecord, load_job
from dexfactory.lru import LRUCache
from dexfactory.rl.checkpoints import policy_record_key
from dexfactory.settings import Settings
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore
from redis import Redis
from redis.asyncio import Redis as AsyncRedis

from services.api.metrics import ApiMetrics

#: Seconds a policy record that is not (yet) trained, or missing, is answered from the cache.
POLICY_RECORD_TTL_S = 5.0
#: Seconds a running job's cached record is trusted at most (bounds staleness should an end go unmarked).
JOB_RECORD_MAX_AGE_S = 30.0


def _trained(record: dict[str, Any] | None) -> bool:
    return record is not None and record.get("status") == "succeeded"


@dataclass(frozen=True)
class JobLookup:
    """What GET /jobs/{id} needs: the record, the live shard states, and whether Redis is complete (no
    loss since its state was rebuilt), so that no shard state means no shard has started."""

    record: JobRecord
    states: dict[int, ShardState]
    redis_complete: bool


class ServiceContext:
    def __init__(self, settings: Settings, store: ObjectStore | None = None) -> None:
        self.settings = settings
        # Pooled: the API serves requests from a thread pool.
        self.redis = Redis.from_url(settings.redis_url, socket_timeout=5, socket_connect_timeout=2)
        # For the async routes (POST /jobs): no thread hop per request.
        self.aredis = AsyncRedis.from_url(settings.redis_url, socket_timeout=5, socket_connect_timeout=2)
        self.staging = BatchedEval(self.aredis)  # POST /jobs: concurrent requests share a round trip
        self.queue = JobQueue(self.redis, settings)
        self.metrics = ApiMetrics(self.queue)
        self._store = store
        self._lock = threading.Lock()
        self._jobs = LRUCache[str, tuple[bytes, JobRecord, float]](4096)  # running jobs: (epoch, record, read at)
        self._policy_records = LRUCache[str, tuple[float, dict[str, Any] | None]](256)
        self.admitter = Admitter(self.redis, lambda: self.store, self.queue, settings)

    @property
    def store(self) -> ObjectStore:
        if self._store is None:
            with self._lock:
                if self._store is None:
                    self._store = self.settings.open_store()
        return self._store

    async def policy_record(self, policy_id: str) -> dict[str, Any] | None:
        """A policy's record from the store, or None. Every job naming a policy checks it, so records are
        cached: a trained one for good (it no longer changes), any other answer for ``POLICY_RECORD_TTL_S``.
        The store is only asked (on a worker thread) on a cache miss."""
        cached = self._policy_records.get(policy_id)
        if cached is not None and (_trained(cached[1]) or time.monotonic() - cached[0] < POLICY_RECORD_TTL_S):
            return cached[1]
        record = await anyio.to_thread.run_sync(self._read_policy_record, policy_id)
        self._policy_records.put(policy_id, (time.monotonic(), record))
        return record

    def _read_policy_record(self, policy_id: str) -> dict[str, Any] | None:
        try:
            record = self.store.get_json(policy_record_key(policy_id))
        except (ObjectNotFoundError, ValueError):
            return None
        return record if isinstance(record, dict) else None

    def job(self, job_id: str) -> JobLookup:
        """A job's record (staged, cached or from the store) and its live shard states, in one Redis round
        trip. Until a job ends its record does not change (ending it sets ``ended_key``), so the record of a
        running job is cached per Redis epoch (for ``JOB_RECORD_MAX_AGE_S`` at most), and polling a job costs
        next to no object-store calls. After a Redis loss (no epoch until the reconciler has rebuilt it) the
        store is read every time."""
        pipe = self.redis.pipeline(transaction=False)
        pipe.get(staged_key(job_id))
        pipe.exists(ended_key(job_id))
        pipe.get(EPOCH)
        pipe.hgetall(shards_key(job_id))
        staged, ended, epoch, raw_states = pipe.execute()
        states = parse_shard_states(raw_states)
        if staged is not None:
            return JobLookup(JobRecord.model_validate_json(staged), states, epoch is not None)
        cached = self._jobs.get(job_id)
        now = time.monotonic()
        if cached is not None and not ended and cached[0] == epoch and now - cached[2] < JOB_RECORD_MAX_AGE_S:
            return JobLookup(cached[1], states, True)
        record = load_job(self.store, job_id)  # JobNotFoundError propagates
        if epoch is not None and not ended and record.state not in TERMINAL_STATES:
            self._jobs.put(job_id, (epoch, record, now))
        return JobLookup(record, states, epoch is not None)

    async def close(self) -> None:
        self.admitter.stop()
        self.redis.close()
        await self.aredis.aclose()
