"""The tasks the API enqueues on ``sim`` (by dotted path): one shard, and a job's finalize step."""

from __future__ import annotations

from typing import Any

from dexfactory.datasets import layout
from dexfactory.datasets.finalize import FinalizeError, finalize_job
from dexfactory.datasets.shard import run_shard
from dexfactory.jobs.progress import (
    JobCancelledError,
    ShardReporter,
    progress_from_store,
    read_shard_states,
    shard_errors,
    summarize,
)
from dexfactory.jobs.record import JobRecord, JobResult, JobState, load_job, now, save_job

from services.sim_worker.context import worker_context


def run_shard_task(job_id: str, shard_index: int) -> dict[str, Any]:
    """Run one shard of a job. Idempotent: a shard that already has its record in the store is not rerun,
    so a retry or a duplicate delivery never duplicates episodes. Exceptions propagate so RQ retries."""
    ctx = worker_context()
    record = load_job(ctx.store, job_id)
    if record.state == JobState.cancelled:
        return {"shard_index": shard_index, "skipped": "job cancelled"}
    spec = record.spec
    try:
        reporter = ShardReporter(
            ctx.redis,
            job_id,
            shard_index,
            spec.shard_target(shard_index),
            ctx.settings.progress_ttl_s,
            heartbeat=ctx.heartbeat,
        )
    except JobCancelledError:
        return {"shard_index": shard_index, "skipped": "job cancelled"}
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
        return {"shard_index": shard_index, "skipped": "job cancelled"}
    except Exception as exc:
        reporter.failed(exc)
        raise
    reporter.finished(shard)
    return {"shard_index": shard_index, "accepted": shard["accepted"], "attempted": shard["attempted"]}


def finalize_task(job_id: str) -> dict[str, Any]:
    """Merge a job's shards into its dataset (runs after every shard succeeded or used up its retries)."""
    ctx = worker_context()
    record = load_job(ctx.store, job_id)
    if record.state in {JobState.cancelled, JobState.succeeded}:
        return {"job_id": job_id, "state": record.state.value}
    states = read_shard_states(ctx.redis, job_id) or progress_from_store(ctx.store, record)
    missing = [i for i in range(record.spec.num_shards) if not ctx.store.exists(layout.shard_record_key(job_id, i))]
    if missing:
        errors = shard_errors(states) or [f"shards {missing} did not finish"]
        return _end(record, JobState.failed, states, errors=errors)
    # One finalize at a time per dataset: two jobs appending to the same dataset must not interleave.
    lock = ctx.redis.lock(f"dexfactory:lock:dataset:{record.store_dataset_id}", timeout=ctx.settings.finalize_timeout_s)
    with lock:
        try:
            manifest = finalize_job(record.spec, job_id, ctx.store, dataset_id=record.store_dataset_id)
            rejected_id = _finalize_rejected(record)
        except FinalizeError as exc:
            return _end(record, JobState.failed, states, errors=[str(exc)])
        _write_dataset_marker(record, manifest)
    job = next(j for j in manifest["jobs"] if j["job_id"] == job_id)
    result = JobResult(
        dataset_id=record.spec.dataset.id,
        rejected_dataset_id=rejected_id,
        dataset_episodes=manifest["info"]["total_episodes"],
        accepted=job["accepted"],
        attempted=job["attempted"],
    )
    return _end(record, JobState.succeeded, states, result=result)


def _finalize_rejected(record: JobRecord) -> str | None:
    """With ``keep_rejected``, the rejected episodes go to ``<dataset>-rejected`` (as in the embedded run)."""
    ctx = worker_context()
    if not record.spec.keep_rejected:
        return None
    shards = [ctx.store.get_json(layout.shard_record_key(record.job_id, i)) for i in range(record.spec.num_shards)]
    if not any(not e["accepted"] for s in shards for e in s["episodes"]):
        return None
    dataset_id = f"{record.spec.dataset.id}-rejected"
    finalize_job(
        record.spec,
        record.job_id,
        ctx.store,
        accepted=False,
        dataset_id=layout.tenant_dataset_id(record.tenant, dataset_id),
    )
    return dataset_id


def _write_dataset_marker(record: JobRecord, manifest: dict[str, Any]) -> None:
    """The tenant's index entry for the dataset: what GET /datasets lists without reading manifests."""
    ctx = worker_context()
    ctx.store.put_json(
        layout.tenant_marker_key(record.tenant, "datasets", record.spec.dataset.id),
        {
            "dataset_id": record.spec.dataset.id,
            "episodes": manifest["info"]["total_episodes"],
            "frames": manifest["info"]["total_frames"],
            "yield": manifest["yield"],
            "jobs": [j["job_id"] for j in manifest["jobs"]],
            "created_at": manifest["created_at"],
            "updated_at": manifest["updated_at"],
        },
    )


def _end(record: JobRecord, state: JobState, states: Any, **changes: Any) -> dict[str, Any]:
    ctx = worker_context()
    latest = load_job(ctx.store, record.job_id)
    if latest.state == JobState.cancelled:  # cancelled while finalizing: the cancel stands
        return {"job_id": record.job_id, "state": latest.state.value}
    save_job(ctx.store, latest.with_state(state, progress=summarize(latest, states), **changes))
    return {"job_id": record.job_id, "state": state.value, "at": now().isoformat()}
