"""A finished job's datasets: the kept rejected episodes first, then the accepted ones, and the job's result.

The embedded default and the sim worker's finalize task both end a job with ``write_job_datasets``; they
differ only in where a dataset lives in the store (the services put a tenant's under its name).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dexfactory.datasets import layout
from dexfactory.datasets.spec import rejected_dataset_id
from dexfactory.generation.finalize import FinalizeError, finalize_job
from dexfactory.jobs.record import JobRecord, JobResult
from dexfactory.storage.base import ObjectStore


@dataclass(frozen=True)
class JobDatasets:
    """What finalizing wrote: each dataset's manifest, by the owner's dataset id, and the job's result, or
    the ``error`` that kept the accepted dataset from being written (the rejected one may still have been)."""

    manifests: dict[str, dict[str, Any]]
    result: JobResult | None = None
    error: str | None = None


def write_job_datasets(record: JobRecord, store: ObjectStore, in_store: Callable[[str], str]) -> JobDatasets:
    """Write the rejected dataset (with ``keep_rejected``, when there are rejected episodes) and then the
    dataset. ``in_store`` maps the owner's dataset id to the store's. Rejected first: they are kept even
    when no episode was accepted, and the error then says where they went."""
    spec, manifests = record.spec, {}
    rejected_id = rejected_dataset_id(spec.target.id) if spec.keep_rejected and _any_rejected(record, store) else None
    if rejected_id is not None:
        manifests[rejected_id] = finalize_job(
            spec, record.job_id, store, accepted=False, dataset_id=in_store(rejected_id)
        )
    try:
        manifest = finalize_job(spec, record.job_id, store, dataset_id=in_store(spec.target.id))
    except FinalizeError as exc:
        kept = f"; the rejected episodes are in dataset {rejected_id!r}" if rejected_id else ""
        return JobDatasets(manifests, error=f"{exc}{kept}")
    manifests[spec.target.id] = manifest
    return JobDatasets(manifests, result=job_result(record, manifest, rejected_id))


def job_result(record: JobRecord, manifest: dict[str, Any], rejected_id: str | None = None) -> JobResult:
    """The job's result from the manifest of its dataset (which lists every job that wrote it)."""
    job = next(j for j in manifest["jobs"] if j["job_id"] == record.job_id)
    return JobResult(
        dataset_id=record.spec.target.id,
        rejected_dataset_id=rejected_id,
        dataset_episodes=manifest["info"]["total_episodes"],
        accepted=job["accepted"],
        attempted=job["attempted"],
    )


def _any_rejected(record: JobRecord, store: ObjectStore) -> bool:
    shards = (store.get_json(layout.shard_record_key(record.job_id, i)) for i in range(record.spec.num_shards))
    return any(not e["accepted"] for s in shards for e in s["episodes"])
