"""Every Redis key the factory writes beside RQ's own, and the heartbeat timings that keep the live ones.

Redis holds queues and live state only (progress, flags, locks, counts): the object store is the truth, so a
lost Redis loses no finished work and the sweep (``dexfactory.jobs.lifecycle``) rebuilds what it needs.
"""

from __future__ import annotations

#: Seconds a running task's heartbeat lasts (RQ's, and a run's liveness key): a killed worker's task counts
#: as abandoned this long after, and the next sweep hands it back or fails its record.
HEARTBEAT_TTL_S = 10
#: Seconds between the heartbeats a worker sends while a task runs (well inside ``HEARTBEAT_TTL_S``).
HEARTBEAT_INTERVAL_S = 3

SWEEP_LOCK = "dexfactory:lock:sweep"
SWEEP_DUE = "dexfactory:sweep:recent"  # set for an interval after each pass: one pass per interval
#: Set: every tenant's shards not yet done.
ALL_PENDING_SHARDS = "dexfactory:pending-shards"


# -- a job's live state --------------------------------------------------------------------------------------
def shards_key(job_id: str) -> str:
    """Hash: shard index → its live state (``dexfactory.jobs.progress.ShardState``)."""
    return f"dexfactory:job:{job_id}:shards"


def cancel_key(job_id: str) -> str:
    """Set when the job is cancelled: running shards stop after their current rollout."""
    return f"dexfactory:job:{job_id}:cancelled"


def recoveries_key(job_id: str) -> str:
    """How often the sweep re-queued the job's finalize step."""
    return f"dexfactory:job:{job_id}:recoveries"


def transition_lock_key(job_id: str) -> str:
    return f"dexfactory:lock:job:{job_id}"


def dataset_lock_key(store_dataset_id: str) -> str:
    """One finalize at a time per dataset: two jobs appending to it must not interleave."""
    return f"dexfactory:lock:dataset:{store_dataset_id}"


# -- a tenant's counts -----------------------------------------------------------------------------------------
def tenant_pending_shards(tenant: str) -> str:
    return f"{ALL_PENDING_SHARDS}:{tenant}"


def tenant_pending_trajectories(tenant: str) -> str:
    """Hash: pending shard id → its trajectories (the shard's target)."""
    return f"dexfactory:pending-trajectories:{tenant}"


def tenant_active_jobs(tenant: str) -> str:
    """Set: the tenant's jobs queued and not yet ended."""
    return f"dexfactory:active-jobs:{tenant}"


def tenant_active_targets(tenant: str) -> str:
    """Hash: the tenant's job queued and not yet ended → the dataset it writes (``"<append 0|1>:<dataset id>"``)."""
    return f"dexfactory:active-targets:{tenant}"


def tenant_lock_key(kind: str, tenant: str) -> str:
    """Held while one request of the tenant's creates a resource of ``kind``: quotas are counted under it."""
    return f"dexfactory:lock:{kind}:{tenant}"


def idempotency_slot(kind: str, tenant: str, key_sha256: str) -> str:
    """The claim of an Idempotency-Key (by its SHA-256) for resources of ``kind``."""
    return f"dexfactory:idempotency:{kind}:{tenant}:{key_sha256}"


# -- runs (trainings, BC runs, evaluations) -----------------------------------------------------------------
def run_alive_key(task_id: str) -> str:
    """Renewed with every heartbeat of the worker running the task: gone, its worker is gone."""
    return f"dexfactory:run:{task_id}:alive"


def bc_cancel_key(run_id: str) -> str:
    """The flag a BC run's trainer looks for between steps: set, it stops the run as ``cancelled``."""
    return f"dexfactory:bc-run:{run_id}:cancelled"


def evaluation_cancel_key(evaluation_id: str) -> str:
    """The flag an evaluation's worker looks for between trials: set, it stops the evaluation as ``cancelled``."""
    return f"dexfactory:evaluation:{evaluation_id}:cancelled"
