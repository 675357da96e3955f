"""The embedded default: a whole generation job in this process, a local folder as the object store."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from dexfactory.datasets import layout
from dexfactory.datasets.finalize import FinalizeError, finalize_job, load_manifest
from dexfactory.datasets.shard import ShardProgress, run_shard
from dexfactory.datasets.spec import GenerationSpec, spec_digest
from dexfactory.rl.checkpoints import load_policy
from dexfactory.sim.render import renderer_for
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.grasp_skill import ResidualPolicy
from dexfactory.storage.base import ObjectStore


def job_id_for(spec: GenerationSpec) -> str:
    """A job id determined by the spec: the same spec names the same job (and its finished shards)."""
    return f"job-{spec_digest(spec)[:16]}"


def run_job(
    spec: GenerationSpec,
    store: ObjectStore,
    *,
    job_id: str | None = None,
    policy: ResidualPolicy | None = None,
    on_progress: Callable[[ShardProgress], None] | None = None,
) -> dict[str, Any]:
    """Run every shard in order (finished shards are skipped), then finalize. Returns the manifest.

    The residual policy is the one the spec names (loaded from the store, or the shipped default) unless
    one is passed in.
    """
    job_id = job_id or job_id_for(spec)
    existing = load_manifest(store, spec.dataset.id)
    if existing is not None and not spec.dataset.append and job_id not in {j["job_id"] for j in existing["jobs"]}:
        # Say so before generating anything, not after.
        raise FinalizeError(f"dataset {spec.dataset.id!r} already exists; set dataset.append=true to add to it")
    if policy is None:
        policy = load_policy(store, spec.policy)
    store.put_json(
        layout.job_record_key(job_id),
        {"job_id": job_id, "spec": spec.model_dump(mode="json"), "created_at": time.time()},
    )
    config = spec.sim_config
    sim = GraspSimulation(config)
    renderer = renderer_for(config.render)
    rejected = 0
    for index in range(spec.num_shards):
        record = run_shard(spec, job_id, index, store, policy=policy, sim=sim, renderer=renderer, progress=on_progress)
        rejected += sum(not e["accepted"] for e in record["episodes"])
    if rejected:  # first: it is worth keeping even when nothing was accepted
        finalize_job(spec, job_id, store, accepted=False, dataset_id=rejected_dataset_id(spec.dataset.id))
    return finalize_job(spec, job_id, store)


#: A job's kept rejected episodes go to the dataset "<id>-rejected" (the API reserves ids ending in it).
REJECTED_SUFFIX = "-rejected"


def rejected_dataset_id(dataset_id: str) -> str:
    """Where a job's kept rejected episodes go."""
    return dataset_id + REJECTED_SUFFIX
