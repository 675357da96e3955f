"""The ``bc`` queue's training task: train the BC run the API recorded (``POST /bc-runs``).

The API writes the ``queued`` record and enqueues ``services.bc_trainer.worker.train_bc_run`` by its dotted
path, so it never imports torch. The task stops a run whose cancel flag is set in Redis
(``dexfactory.jobs.queue.bc_cancel_key``) or whose record says ``cancelled``; it ends the record
``cancelled``. Any error ends it ``failed`` with the error. A worker asked to stop (SIGTERM) stops training
at its next step and hands the run back to the queue (its record ``queued``), for a try from the start.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime
from typing import Any

import torch
from dexfactory.bc.record import BCRunRecord, read_bc_run, update_bc_run
from dexfactory.bc.train import BCRunInterrupted, train_bc
from dexfactory.jobs.redis_keys import bc_cancel_key
from dexfactory.settings import get_settings
from redis import Redis

from services.worker import hand_back, stopping

#: Threads for torch's intra-op work: the worker's two cores (the sampler runs between steps, not beside).
TORCH_THREADS = 2
#: Seconds between looks at the record for a ``cancelled`` status (the Redis flag is read every step).
RECORD_POLL_S = 5.0
#: Fields of the final record the task returns (RQ keeps them as its result).
SUMMARY = {"run_id", "status", "progress", "checkpoint", "train_samples_per_s", "error"}


def _summary(record: BCRunRecord) -> dict[str, Any]:
    summary: dict[str, Any] = record.model_dump(mode="json", include=SUMMARY)
    return summary


def warm_up() -> None:
    """Set the thread count once, before the first task."""
    torch.set_num_threads(TORCH_THREADS)


def train_bc_run(run_id: str) -> dict[str, Any]:
    """Train BC run ``run_id`` as its record says; returns a summary of the final record."""
    from rq import get_current_job

    torch.set_num_threads(TORCH_THREADS)
    settings = get_settings()
    store = settings.open_store()
    record = read_bc_run(store, run_id)
    if record is None:
        raise LookupError(f"no BC run {run_id!r}")
    redis = Redis.from_url(settings.redis_url)
    flag = bc_cancel_key(run_id)
    if record.status in {"succeeded", "failed", "cancelled"}:  # ended before this (re)try started
        return _summary(record)
    if redis.exists(flag):
        return _summary(update_bc_run(store, run_id, status="cancelled", finished_at=datetime.now(UTC)))
    job = get_current_job()
    looked = [time.monotonic()]

    def should_stop() -> bool:
        if redis.exists(flag):
            return True
        if time.monotonic() - looked[0] >= RECORD_POLL_S:
            looked[0] = time.monotonic()
            current = read_bc_run(store, run_id)
            return current is not None and current.status == "cancelled"
        return False

    def progress(done: int, total: int, latest: dict[str, Any]) -> None:
        if job is not None:
            job.meta["progress"] = {"epochs_done": done, "epochs": total, **latest}
            job.save_meta()  # type: ignore[no-untyped-call]

    try:
        final = train_bc(
            record.spec, run_id, store, record.tenant, progress=progress, should_stop=should_stop,
            should_interrupt=stopping,
        )  # fmt: skip
    except BCRunInterrupted as exc:
        hand_back(str(exc))
    finally:
        redis.close()
    return _summary(final)
