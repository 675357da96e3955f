"""The embedded default: a whole generation job in this process, a local folder as the object store.

It writes the same ``JobRecord`` as the services, under the same id scheme. A run of a spec already run in
that folder (the same spec digest) continues that job: its finished shards are reused, not generated again.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dexfactory.datasets import layout
from dexfactory.datasets.manifest import load_manifest
from dexfactory.datasets.spec import GenerationSpec, spec_digest
from dexfactory.generation.finalize import FinalizeError
from dexfactory.generation.job_datasets import write_job_datasets
from dexfactory.generation.shard import ShardProgress, run_shard
from dexfactory.jobs.lifecycle import resolved
from dexfactory.jobs.record import JOBS, JobNotFoundError, JobRecord, load_job, now, save_job
from dexfactory.rl.checkpoints import load_policy
from dexfactory.runs import RunStatus
from dexfactory.sim.render import renderer_for
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.grasp_skill import ResidualPolicy
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

#: The tenant of embedded jobs (their datasets live at ``datasets/<id>/``, without a tenant prefix).
LOCAL_TENANT = "local"


class ExistingDatasetError(FinalizeError):
    """The spec makes a new dataset (no append) under an id that is taken: said before anything is generated."""

    def __init__(self, dataset_id: str) -> None:
        super().__init__(f"dataset {dataset_id!r} already exists; set dataset.append=true to add to it")
        self.dataset_id = dataset_id


@dataclass(frozen=True)
class EmbeddedRun:
    """What one ``run_job`` call did: the job's record and manifest, and the work done in this call
    (``shards_reused`` were finished by an earlier run and not generated again)."""

    record: JobRecord
    manifest: dict[str, Any]
    shards_reused: int
    attempted_now: int
    accepted_now: int
    wall_s: float


def run_job(
    spec: GenerationSpec,
    store: ObjectStore,
    *,
    policy: ResidualPolicy | None = None,
    on_progress: Callable[[ShardProgress], None] | None = None,
) -> EmbeddedRun:
    """Run every shard in order (shards an earlier run of this spec finished are reused), then finalize.

    The residual policy is the one the spec names (loaded from the store, or the shipped default) unless
    one is passed in."""
    start = time.perf_counter()
    record = _job_for(spec, store)
    spec, job_id = record.spec, record.job_id
    existing = load_manifest(store, spec.target.id)
    if existing is not None and not spec.target.append and job_id not in {j["job_id"] for j in existing["jobs"]}:
        # Say so before generating anything, not after.
        raise ExistingDatasetError(spec.target.id)
    if policy is None:
        policy = load_policy(store, spec.policy)
    sim, renderer = GraspSimulation(spec.sim_config), renderer_for(spec.render)
    reused = attempted = accepted = 0
    for index in range(spec.num_shards):
        done_before = store.exists(layout.shard_record_key(job_id, index))
        shard = run_shard(spec, job_id, index, store, policy=policy, sim=sim, renderer=renderer, progress=on_progress)
        if done_before:
            reused += 1
        else:
            attempted, accepted = attempted + shard["attempted"], accepted + shard["accepted"]
    written = write_job_datasets(record, store, in_store=lambda dataset_id: dataset_id)  # no tenant folders
    if written.error is not None:
        raise FinalizeError(written.error)
    if record.state != RunStatus.succeeded:
        record = record.with_state(RunStatus.succeeded, result=written.result)
        save_job(store, record)
    manifest = written.manifests[spec.target.id]
    return EmbeddedRun(record, manifest, reused, attempted, accepted, time.perf_counter() - start)


def _job_for(spec: GenerationSpec, store: ObjectStore) -> JobRecord:
    """The job an earlier run of this spec made in this store, or a new one."""
    digest = spec_digest(spec)
    marker = layout.idempotency_key_marker(LOCAL_TENANT, digest)
    try:
        return load_job(store, store.get_json(marker)["job_id"])
    except (ObjectNotFoundError, JobNotFoundError):
        pass
    job_id, t = JOBS.new_id(), now()
    record = JobRecord(
        job_id=job_id, tenant=LOCAL_TENANT, spec=resolved(spec, job_id), request_hash=digest,
        created_at=t, updated_at=t,
    )  # fmt: skip
    save_job(store, record)
    store.put_json(marker, {"job_id": job_id, "request_hash": digest})
    return record
