"""The sim queue's tasks: one shard, a job's finalize step, and a library object's import."""

from __future__ import annotations

import logging
from typing import Any

from dexfactory.datasets import layout
from dexfactory.datasets.manifest import load_manifest, write_dataset_marker
from dexfactory.generation.job_datasets import job_result, write_job_datasets
from dexfactory.generation.shard import run_shard
from dexfactory.jobs.locks import renewed_lock
from dexfactory.jobs.record import JobRecord, load_job
from dexfactory.jobs.redis_keys import dataset_lock_key
from dexfactory.objects.import_object import import_object
from dexfactory.runs import ENDED
from redis.exceptions import RedisError
from rq import get_current_job

from services.sim_worker.context import worker_context
from services.sim_worker.reporter import JobCancelledError, ShardReporter
from services.worker import HandedBack

log = logging.getLogger(__name__)

#: Seconds the per-dataset finalize lock lives without renewal: a killed finalize frees it this soon.
DATASET_LOCK_S = 30


def run_shard_task(job_id: str, shard_index: int) -> dict[str, Any]:
    """Run one shard of a job. Idempotent: a shard that already has its record in the store is not rerun,
    so a retry or a duplicate delivery never duplicates episodes. Exceptions propagate so RQ retries."""
    ctx = worker_context()
    record = load_job(ctx.store, job_id)
    if record.state in ENDED:  # cancelled, or failed before it could be queued completely
        return _skipped(record, shard_index, f"job {record.state.value}")
    spec = record.spec
    try:
        reporter = ShardReporter(
            ctx.redis, job_id, shard_index, spec.shard_target(shard_index), ctx.settings.progress_ttl_s
        )
    except JobCancelledError:
        return _skipped(record, shard_index, "job cancelled")
    try:
        shard = run_shard(
            spec,
            job_id,
            shard_index,
            ctx.store,
            policy=ctx.policy(spec.policy),
            sim=ctx.simulation(spec.sim_config),
            renderer=ctx.renderer(spec.render),
            progress=reporter,
        )
    except JobCancelledError:
        reporter.stopped()
        return _skipped(record, shard_index, "job cancelled")
    except HandedBack:
        raise
    except Exception as exc:
        reporter.failed(exc)
        raise
    reporter.finished(shard)
    _shard_done(record, shard_index)
    return {"shard_index": shard_index, "accepted": shard["accepted"], "attempted": shard["attempted"]}


def _skipped(record: JobRecord, shard_index: int, why: str) -> dict[str, Any]:
    _shard_done(record, shard_index)  # it no longer counts against the limits
    return {"shard_index": shard_index, "skipped": why}


def _shard_done(record: JobRecord, shard_index: int) -> None:
    """Take the shard off the backpressure books; with Redis unreachable, the job's end takes it off."""
    try:
        worker_context().jobs.queue.shard_done(record, shard_index)
    except RedisError:
        log.warning("job %s shard %d: done, but Redis is unreachable to say so", record.job_id, shard_index)


def finalize_task(job_id: str) -> dict[str, Any]:
    """Merge a job's shards into its dataset (runs after every shard succeeded or used up its retries).

    Every way out ends the record: a ``FinalizeError`` fails the job with its message; any other error
    (the store or Redis failing) fails it too on the last try, then propagates so RQ records it (an earlier
    try leaves the record queued for the retry)."""
    ctx = worker_context()
    record = load_job(ctx.store, job_id)
    if record.state in ENDED:
        return _summary(record)
    try:
        lock = dataset_lock_key(record.store_dataset_id)
        with renewed_lock(ctx.redis, lock, DATASET_LOCK_S, wait_s=ctx.settings.finalize_timeout_s) as held:
            if not held:
                raise TimeoutError(f"dataset {record.spec.target.id!r} was being finalized by another job throughout")
            if not ctx.jobs.claim_finalize(record):  # cancelled before finalize could start: the cancel stands
                return _summary(load_job(ctx.store, job_id))
            missing = [
                i for i in range(record.spec.num_shards) if not ctx.store.exists(layout.shard_record_key(job_id, i))
            ]
            if missing:
                errors = ctx.jobs.view(record).errors or [f"shards {missing} did not finish"]
                return _summary(ctx.jobs.fail(record, errors))
            return _summary(_merge(record))
    except Exception as exc:
        current = get_current_job()
        if current is None or not current.retries_left:
            _end_after(record, exc)
        raise


def _end_after(record: JobRecord, exc: Exception) -> None:
    """End the record after an unexpected error on the last try: succeeded if the dataset was written with
    this job in it (only its marker or the record's write failed), else failed."""
    ctx = worker_context()
    manifest = load_manifest(ctx.store, record.store_dataset_id)
    job = next((j for j in (manifest or {}).get("jobs", []) if j["job_id"] == record.job_id), None)
    if manifest is None or job is None:
        ctx.jobs.fail(record, [f"finalize failed: {type(exc).__name__}: {exc}"[:2000]])
        return
    write_dataset_marker(ctx.store, record.tenant, record.spec.target.id, manifest)
    ctx.jobs.succeed(record, job_result(record, manifest))


def _merge(record: JobRecord) -> JobRecord:
    """Write the job's datasets (``write_job_datasets``), list them as the tenant's, and end the record.
    A rejected dataset is a dataset of the tenant's like any other (the API reserves its suffix, so the id
    is never a user's)."""
    ctx = worker_context()
    written = write_job_datasets(
        record, ctx.store, in_store=lambda dataset_id: layout.tenant_dataset_id(record.tenant, dataset_id)
    )
    for dataset_id, manifest in written.manifests.items():
        write_dataset_marker(ctx.store, record.tenant, dataset_id, manifest)
    if written.result is None:
        return ctx.jobs.fail(record, [written.error or "finalize wrote no dataset"])
    return ctx.jobs.succeed(record, written.result)


def _summary(record: JobRecord) -> dict[str, Any]:
    return {"job_id": record.job_id, "state": record.state.value}


def import_object_task(object_id: str) -> dict[str, Any]:
    """Import one library object (its model and pictures); its record says how it ended."""
    record = import_object(worker_context().store, object_id)
    return {"object_id": object_id, "status": record.status.value, "error": record.error}
