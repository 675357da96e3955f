"""The progress callback a sim worker gives each shard it runs: the shard's live state in Redis."""

from __future__ import annotations

import time
from typing import Any

from dexfactory.datasets.shard import ShardProgress
from dexfactory.jobs.progress import ShardState, cancel_key, shards_key
from redis import Redis


class JobCancelledError(RuntimeError):
    """Raised inside a running shard when its job is cancelled: the worker stops after the current rollout."""


class ShardReporter:
    """The progress callback of one shard execution: writes its state after each rollout and stops the
    shard (``JobCancelledError``) once its job is cancelled."""

    def __init__(self, redis: Redis, job_id: str, shard_index: int, target: int, ttl_s: int) -> None:
        self.redis, self.job_id, self.shard_index, self.ttl_s = redis, job_id, shard_index, ttl_s
        previous = self.redis.hget(shards_key(job_id), str(shard_index))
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
        *_, cancelled = pipe.execute()
        if cancelled and self.state.status == "running":
            raise JobCancelledError(f"job {self.job_id} was cancelled")

    def __call__(self, progress: ShardProgress) -> None:
        self._write(attempted=progress.attempted, accepted=progress.accepted)

    def finished(self, record: dict[str, Any]) -> None:
        self._write(status="done", attempted=record["attempted"], accepted=record["accepted"])

    def failed(self, error: BaseException) -> None:
        self._write(status="failed", error=f"{type(error).__name__}: {error}"[:2000])

    def stopped(self) -> None:
        self._write(status="cancelled")
