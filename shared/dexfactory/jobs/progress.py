"""Live progress of a job's shards in Redis (written by ``services.sim_worker.reporter``), and the cancel
flag the workers watch.

One hash per job, ``dexfactory:job:<id>:shards``, one field per shard index holding a small JSON state the
shard's worker rewrites after every rollout. Redis is not the truth: if it is lost, progress is rebuilt from
the shard records in the object store (``progress_from_store``), and finished jobs carry a final snapshot in
their record.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime
from typing import Literal

from pydantic import BaseModel, Field
from redis import Redis

from dexfactory.datasets import layout
from dexfactory.jobs.record import JobProgress, JobRecord
from dexfactory.jobs.redis_keys import cancel_key, shards_key
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

ShardStatus = Literal["running", "done", "failed", "cancelled"]


class ShardState(BaseModel):
    status: ShardStatus = "running"
    target: int = Field(ge=0)
    attempted: int = 0
    accepted: int = 0
    tries: int = 0
    error: str | None = None
    started_at: float = Field(description="Unix time of the shard's first try")
    updated_at: float


def read_shard_states(redis: Redis, job_id: str) -> dict[int, ShardState]:
    return parse_shard_states(redis.hgetall(shards_key(job_id)))  # type: ignore[arg-type]


def parse_shard_states(raw: dict[bytes, bytes]) -> dict[int, ShardState]:
    """The shard states of one job's hash (``HGETALL shards_key``)."""
    return {int(k): ShardState.model_validate_json(v) for k, v in raw.items()}


def mark_cancelled(redis: Redis, job_id: str, ttl_s: int) -> None:
    redis.set(cancel_key(job_id), b"1", ex=ttl_s)


def summarize(record: JobRecord, states: dict[int, ShardState], now_s: float | None = None) -> JobProgress:
    """Progress of a job from its shards' states (shards without a state have not started)."""
    now_s = time.time() if now_s is None else now_s
    accepted = sum(s.accepted for s in states.values())
    attempted = sum(s.attempted for s in states.values())
    target = record.spec.num_trajectories
    started = min((s.started_at for s in states.values()), default=None)
    running = any(s.status == "running" for s in states.values())
    end = now_s if running else max((s.updated_at for s in states.values()), default=now_s)
    rate = accepted / (end - started) if started is not None and end > started and accepted else None
    remaining = max(0, target - accepted)
    return JobProgress(
        shards_total=record.spec.num_shards,
        shards_done=sum(s.status == "done" for s in states.values()),
        shards_running=sum(s.status == "running" for s in states.values()),
        shards_failed=sum(s.status == "failed" for s in states.values()),
        shard_tries=sum(s.tries for s in states.values()),
        target=target,
        attempted=attempted,
        accepted=accepted,
        yield_=accepted / attempted if attempted else 0.0,
        rate_per_s=rate,
        eta_s=(0.0 if remaining == 0 else remaining / rate) if rate else None,
        started_at=datetime.fromtimestamp(started, UTC) if started is not None else None,
    )


def progress_from_store(store: ObjectStore, record: JobRecord) -> dict[int, ShardState]:
    """Shard states rebuilt from the finished shards' records (what survives losing Redis)."""
    done = {k for k in store.list(layout.job_prefix(record.job_id) + "shards/") if k.endswith("/shard.json")}
    states: dict[int, ShardState] = {}
    for index in range(record.spec.num_shards):
        key = layout.shard_record_key(record.job_id, index)
        if key not in done:
            continue
        t = record.created_at.timestamp()
        try:
            shard = store.get_json(key)
            states[index] = ShardState(
                status="done", target=shard["target"], attempted=shard["attempted"], accepted=shard["accepted"],
                tries=1, started_at=t, updated_at=t,
            )  # fmt: skip
        except (ObjectNotFoundError, KeyError, TypeError, ValueError):  # gone, or unreadable: finalize says why
            continue
    return states


def shard_errors(states: dict[int, ShardState]) -> list[str]:
    return [f"shard {i} (try {s.tries}): {s.error}" for i, s in sorted(states.items()) if s.error]
