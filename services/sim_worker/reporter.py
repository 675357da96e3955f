"""The progress callback a sim worker gives each shard it runs: the shard's live state in Redis.

Progress is best effort: while Redis is unreachable (restarting, failing over) the shard goes on and its
state is written again after the next rollout; its outputs and record go to the object store, the truth.
After each rollout the shard stops if its job was cancelled, or hands itself back to the queue if its
worker is stopping (SIGTERM)."""

from __future__ import annotations

import logging
import time
from typing import Any

from dexfactory.generation.shard import ShardProgress
from dexfactory.jobs.progress import ShardState
from dexfactory.jobs.redis_keys import cancel_key, shards_key
from redis import Redis
from redis.exceptions import RedisError

from services.worker import hand_back, stopping

log = logging.getLogger(__name__)


class JobCancelledError(RuntimeError):
    """Raised inside a running shard when its job is cancelled: the worker stops after the current rollout."""


class ShardReporter:
    """The progress callback of one shard execution: writes its state after each rollout and stops the
    shard (``JobCancelledError``) once its job is cancelled."""

    def __init__(self, redis: Redis, job_id: str, shard_index: int, target: int, ttl_s: int) -> None:
        self.redis, self.job_id, self.shard_index, self.ttl_s = redis, job_id, shard_index, ttl_s
        try:
            previous = self.redis.hget(shards_key(job_id), str(shard_index))
        except RedisError:
            log.warning("job %s shard %d: Redis unreachable; starting without its earlier state", job_id, shard_index)
            previous = None
        t = time.time()
        if previous is None:
            self.state = ShardState(target=target, started_at=t, updated_at=t)
        else:  # a retry: keep the first start (for the rate) and count the try
            self.state = ShardState.model_validate_json(previous)
        self.state = self.state.model_copy(update={"status": "running", "tries": self.state.tries + 1, "error": None})
        self._write()

    def _write(self, **changes: Any) -> None:
        self.state = self.state.model_copy(update={**changes, "updated_at": time.time()})
        pipe = self.redis.pipeline(transaction=False)
        pipe.hset(shards_key(self.job_id), str(self.shard_index), self.state.model_dump_json())
        pipe.expire(shards_key(self.job_id), self.ttl_s)
        pipe.exists(cancel_key(self.job_id))
        try:
            *_, cancelled = pipe.execute()
        except RedisError:  # progress waits for the next rollout; the cancel flag is read then too
            log.warning("job %s shard %d: Redis unreachable; progress not written", self.job_id, self.shard_index)
            cancelled = False
        if cancelled and self.state.status == "running":
            raise JobCancelledError(f"job {self.job_id} was cancelled")

    def __call__(self, progress: ShardProgress) -> None:
        self._write(attempted=progress.attempted, accepted=progress.accepted)
        if stopping():  # after this rollout; another worker reruns the shard from its start
            self._write(attempted=0, accepted=0)
            hand_back(f"job {self.job_id} shard {self.shard_index}: the worker is stopping")

    def finished(self, record: dict[str, Any]) -> None:
        self._write(status="done", attempted=record["attempted"], accepted=record["accepted"])

    def failed(self, error: BaseException) -> None:
        self._write(status="failed", error=f"{type(error).__name__}: {error}"[:2000])

    def stopped(self) -> None:
        self._write(status="cancelled")
