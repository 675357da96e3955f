"""A generation job from its POST to its end: the one module that writes job records.

- ``create`` (POST /jobs): check the limits, claim the Idempotency-Key, write the record, enqueue the
  shards and the finalize step. When it returns, the job is durable.
- ``cancel`` (POST /jobs/{id}/cancel), and ``claim_finalize`` / ``succeed`` / ``fail`` (the finalize
  task): ordered by the job's transition lock, so a cancel either wins before finalize starts writing the
  dataset or is refused.
- ``sweep`` (a loop in the sim workers): the store is the truth and Redis may be lost, so every active job
  (a marker under ``active-jobs/``) whose finalize step is missing or ended without ending the job gets
  what is missing enqueued again; a killed worker's shard is handed back to the queue by RQ's own
  abandoned-job cleanup, run here every pass.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from typing import Any

from redis import Redis
from redis.exceptions import RedisError
from rq.registry import StartedJobRegistry

from dexfactory.datasets import layout
from dexfactory.datasets.spec import AUTO_POLICY, DatasetTarget, GenerationSpec, spec_digest
from dexfactory.jobs.locks import transition_lock
from dexfactory.jobs.progress import (
    ShardState,
    is_finalizing,
    mark_finalizing,
    progress_from_store,
    read_shard_states,
    shard_errors,
    summarize,
)
from dexfactory.jobs.queue import FINALIZE_ENDED, JobQueue
from dexfactory.jobs.record import (
    TERMINAL_STATES,
    JobNotFoundError,
    JobProgress,
    JobRecord,
    JobResult,
    JobState,
    load_job,
    new_resource_id,
    now,
    resource_age_s,
    save_job,
)
from dexfactory.rl.policy_record import (
    DEFAULT_POLICY_ID,
    REFERENCE,
    default_policy_for,
    read_policy_record,
    shipped_record,
)
from dexfactory.settings import Settings
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

log = logging.getLogger(__name__)

#: Seconds a replay waits for the record of a job another request is still creating.
REPLAY_WAIT_S = 5.0
#: Seconds after its creation before the sweep takes up a job that has no finalize step queued (its POST
#: may still be enqueueing it).
SWEEP_GRACE_S = 60.0
SWEEP_LOCK = "dexfactory:lock:sweep"


class JobRejectedError(ValueError):
    """The request cannot make a job: ``field`` (a path in the body, or a header) and what to do."""

    def __init__(self, field: tuple[str, ...], message: str, value: object, where: str = "body") -> None:
        super().__init__(message)
        self.loc, self.value = (where, *field), value


class JobConflictError(RuntimeError):
    """The request conflicts with what exists (a dataset, a job that has ended or is finalizing)."""


class FactoryBusyError(RuntimeError):
    """Too many shards are pending: try again after ``retry_after_s``."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


@dataclass(frozen=True)
class JobStatus:
    """A job as it stands: the record's state (``running`` derived from the shards) and live progress."""

    state: JobState
    progress: JobProgress
    errors: list[str]


def resolved(spec: GenerationSpec, job_id: str) -> GenerationSpec:
    """The spec as the job runs it: ``policy: auto`` replaced by the factory's default for its hand and
    timing, and a dataset named after the job where the spec names none."""
    changes: dict[str, Any] = {}
    if spec.policy == AUTO_POLICY:
        changes["policy"] = default_policy_for(spec.scene.hand, spec.timing)
    if spec.dataset is None:
        changes["dataset"] = DatasetTarget(id="ds-" + job_id.removeprefix("job-"))
    return spec.model_copy(update=changes) if changes else spec


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


class Jobs:
    """The jobs of one factory: its Redis, object store, queues and settings."""

    def __init__(self, redis: Redis, store: ObjectStore, queue: JobQueue, settings: Settings) -> None:
        self.redis, self.store, self.queue, self.settings = redis, store, queue, settings

    # -- create -----------------------------------------------------------------------------------------
    def create(self, tenant: str, spec: GenerationSpec, idempotency_key: str | None = None) -> tuple[JobRecord, bool]:
        """Make the job durable and queue it; returns the record and whether it is a replay of an earlier
        request with the same Idempotency-Key (and body)."""
        digest = spec_digest(spec)
        job_id = new_resource_id("job")
        claim = {"job_id": job_id, "request_hash": digest}
        slot = None
        if idempotency_key is not None:
            slot = f"dexfactory:idempotency:{tenant}:{_sha256(idempotency_key)}"
            if not self.redis.set(slot, json.dumps(claim), nx=True, ex=self.settings.idempotency_ttl_s):
                return self._replay(tenant, idempotency_key, digest, json.loads(self.redis.get(slot) or "null")), True
            durable = self._claimed_before(tenant, idempotency_key)  # a claim Redis lost
            if durable is not None:
                self.redis.set(slot, json.dumps(durable), ex=self.settings.idempotency_ttl_s)
                return self._replay(tenant, idempotency_key, digest, durable), True
        try:
            spec = self._checked(tenant, resolved(spec, job_id))
            t = now()
            record = JobRecord(
                job_id=job_id, tenant=tenant, spec=spec, request_hash=digest, idempotency_key=idempotency_key,
                created_at=t, updated_at=t,
            )  # fmt: skip
            # The markers first, so the sweep and the listing see every record there is.
            self.store.put_json(layout.active_job_key(job_id), {"job_id": job_id})
            self.store.put_json(layout.tenant_marker_key(tenant, "jobs", job_id), {"job_id": job_id})
            save_job(self.store, record)
        except BaseException:
            if slot is not None:  # no job: the key is free for the client's retry
                self.redis.delete(slot)
            raise
        # From here on the job exists: a failure keeps the key's claim, so a retry replays the job.
        if idempotency_key is not None:
            self.store.put_json(self._claim_marker(tenant, idempotency_key), claim)
        try:  # the record before the queue entries, so a shard always finds its job
            self.queue.submit(record)
        except RedisError:  # the job is durable: the sweep queues it once Redis answers again
            log.warning("job %s is stored but not queued (Redis unavailable); the sweep will queue it", job_id)
        return record, False

    @staticmethod
    def _claim_marker(tenant: str, key: str) -> str:
        return layout.idempotency_key_marker(tenant, _sha256(key))

    def _claimed_before(self, tenant: str, key: str) -> dict[str, Any] | None:
        try:
            claim: dict[str, Any] = self.store.get_json(self._claim_marker(tenant, key))
        except ObjectNotFoundError:
            return None
        return claim

    def _replay(self, tenant: str, key: str, digest: str, claim: dict[str, Any] | None) -> JobRecord:
        if claim is None:  # expired between the two calls: rare enough to let the client retry
            raise JobConflictError(f"Idempotency-Key {key!r} changed while this request read it; retry")
        if claim["request_hash"] != digest:
            raise JobRejectedError(
                ("Idempotency-Key",),
                f"Idempotency-Key {key!r} was already used with a different request body (job {claim['job_id']}); "
                "use a new key for a new job",
                key,
                where="header",
            )
        deadline = time.monotonic() + REPLAY_WAIT_S
        while True:  # the first request may still be writing the record
            try:
                return self.get(tenant, claim["job_id"])
            except JobNotFoundError:
                if time.monotonic() > deadline:
                    raise JobConflictError(
                        f"Idempotency-Key {key!r} names job {claim['job_id']}, which is not there (yet); retry"
                    ) from None
                time.sleep(0.05)

    def _checked(self, tenant: str, spec: GenerationSpec) -> GenerationSpec:
        """The (resolved) spec, once it passes what only the server can check."""
        s = self.settings
        if spec.num_trajectories > s.max_trajectories:
            raise JobRejectedError(
                ("num_trajectories",),
                f"num_trajectories must be at most {s.max_trajectories} (this server's limit), "
                f"got {spec.num_trajectories}",
                spec.num_trajectories,
            )
        if spec.num_shards > s.max_shards_per_job:
            raise JobRejectedError(
                ("shard_size",),
                f"{spec.num_trajectories} trajectories in shards of {spec.shard_size} make {spec.num_shards} "
                f"shards; at most {s.max_shards_per_job} are allowed: raise shard_size to at least "
                f"{-(-spec.num_trajectories // s.max_shards_per_job)}",
                spec.shard_size,
            )
        self._check_backlog(tenant, spec.num_shards)
        if spec.policy != REFERENCE:
            problem = self._policy_problem(tenant, spec)
            if problem:
                raise JobRejectedError(("policy",), problem, spec.policy)
        dataset = layout.dataset_prefix(layout.tenant_dataset_id(tenant, spec.target.id)) + layout.MANIFEST_PATH
        if not spec.target.append and self.store.exists(dataset):
            raise JobConflictError(
                f"dataset {spec.target.id!r} already exists; set dataset.append=true to add to it, or pick another id"
            )
        return spec

    def _check_backlog(self, tenant: str, shards: int) -> None:
        """429 past the pending-shard limits; a job alone on an idle queue is always taken."""
        s = self.settings
        mine, everyone = self.queue.pending_shards(tenant)
        for pending, limit, whose in (
            (mine, s.max_pending_shards_per_tenant, "your"),
            (everyone, s.max_pending_shards, "the factory's"),
        ):
            if pending and pending + shards > limit:
                raise FactoryBusyError(
                    f"{pending} of {whose} shards are still pending and this job adds {shards} "
                    f"(limit {limit}): retry later, or ask for fewer trajectories",
                    s.busy_retry_after_s,
                )

    def _policy_problem(self, tenant: str, spec: GenerationSpec) -> str | None:
        """Why the spec's policy cannot generate this job for this tenant (None: it can)."""
        # The shipped default has no record in a service's store (trained policies have "pol-" ids).
        shipped = spec.policy == DEFAULT_POLICY_ID
        record = shipped_record() if shipped else read_policy_record(self.store, spec.policy)
        if record is None or record.tenant not in {None, tenant}:
            return f"no policy {spec.policy!r}; use 'reference', 'auto' or the id of a trained policy"
        if record.status != "succeeded" or record.checkpoint is None:
            return f"policy {spec.policy!r} is {record.status!r}, not ready to generate with"
        problem = record.mismatch(spec.scene.hand, spec.timing)
        return f"policy {spec.policy!r} cannot generate this job: {problem}" if problem else None

    # -- read -------------------------------------------------------------------------------------------
    def get(self, tenant: str, job_id: str) -> JobRecord:
        """The tenant's job (another tenant's job does not exist for this one)."""
        record = load_job(self.store, job_id)
        if record.tenant != tenant:
            raise JobNotFoundError(f"no job {job_id!r}")
        return record

    def status(self, record: JobRecord, *, fresh: bool = False) -> JobStatus:
        """``fresh``: the job was created just now, so no shard has a state to look up yet."""
        if record.state in TERMINAL_STATES and record.progress is not None:
            return JobStatus(record.state, record.progress, record.errors)
        states = {} if fresh else self._shard_states(record)
        running = record.state == JobState.queued and bool(states)
        state = JobState.running if running else record.state
        return JobStatus(state, summarize(record, states), record.errors or shard_errors(states))

    def _shard_states(self, record: JobRecord) -> dict[int, ShardState]:
        # Redis holds them while shards run; after a Redis loss the store's shard records tell.
        return read_shard_states(self.redis, record.job_id) or progress_from_store(self.store, record)

    # -- transitions ------------------------------------------------------------------------------------
    def cancel(self, tenant: str, job_id: str) -> JobRecord:
        """Cancel a job before its finalize step claims it; after that it ends on its own (a conflict)."""
        record = self.get(tenant, job_id)
        if record.state in TERMINAL_STATES:  # no lock for the common refusal
            raise JobConflictError(f"job {job_id} has already {record.state.value}")
        with transition_lock(self.redis, job_id):  # the finalize step takes it too before it starts writing
            record = load_job(self.store, job_id)
            if record.state in TERMINAL_STATES:
                raise JobConflictError(f"job {job_id} has already {record.state.value}")
            if is_finalizing(self.redis, job_id):
                raise JobConflictError(
                    f"job {job_id} is being finalized (its dataset is being written) and can no longer be "
                    "cancelled; it ends on its own"
                )
            self.queue.cancel(record)
            return self._end(record, JobState.cancelled)

    def claim_finalize(self, record: JobRecord) -> bool:
        """Mark the job as finalizing, unless it was cancelled first (the transition lock orders the two)."""
        with transition_lock(self.redis, record.job_id):
            if load_job(self.store, record.job_id).state in TERMINAL_STATES:
                return False
            mark_finalizing(self.redis, record.job_id, self.settings.finalize_timeout_s)
            return True

    def succeed(self, record: JobRecord, result: JobResult) -> JobRecord:
        return self._end(record, JobState.succeeded, result=result)

    def fail(self, record: JobRecord, errors: list[str]) -> JobRecord:
        return self._end(record, JobState.failed, errors=errors)

    def _end(self, record: JobRecord, state: JobState, **changes: Any) -> JobRecord:
        """Write the job's final record with a progress snapshot (unless it has ended already: the first
        end stands), then retire it from the queue's books and the sweep's."""
        latest = load_job(self.store, record.job_id)
        if latest.state not in TERMINAL_STATES:
            states = self._shard_states(latest)
            errors = changes.pop("errors", None) or shard_errors(states)
            latest = latest.with_state(state, progress=summarize(latest, states), errors=errors, **changes)
            save_job(self.store, latest)
        self.queue.forget(latest)
        self.store.delete(layout.active_job_key(latest.job_id))
        return latest

    # -- recovery ---------------------------------------------------------------------------------------
    def sweep(self) -> dict[str, int]:
        """One recovery pass, unless another process's pass holds the sweep lock. Returns what it did."""
        done = {"resubmitted": 0, "failed": 0, "retired": 0}
        if not self.redis.set(SWEEP_LOCK, b"1", nx=True, ex=max(1, round(self.settings.sweep_interval_s))):
            return done
        for queue in (self.queue.sim, self.queue.rl):  # a dead worker's job: retried, or failed if out of tries
            StartedJobRegistry(queue=queue).cleanup()
        for key in self.store.list(layout.ACTIVE_JOBS):
            job_id = key.removeprefix(layout.ACTIVE_JOBS)
            try:
                outcome = self._recover(job_id)
            except Exception:  # one job's trouble (a bad record, a store hiccup) must not stop the pass
                log.exception("recovering job %s failed; the next pass tries again", job_id)
                continue
            if outcome:
                done[outcome] += 1
        if any(done.values()):
            log.warning("sweep: %s", done)
        return done

    def _recover(self, job_id: str) -> str | None:
        with transition_lock(self.redis, job_id):
            try:
                record = load_job(self.store, job_id)
            except JobNotFoundError:
                if resource_age_s(job_id) > SWEEP_GRACE_S:  # its POST died before writing the record
                    self.store.delete(layout.active_job_key(job_id))
                return None
            if record.state in TERMINAL_STATES:  # its end was written, the marker not yet removed
                self._end(record, record.state)
                return "retired"
            status = self.queue.finalize_status(job_id)
            if status is None and resource_age_s(job_id) < SWEEP_GRACE_S:
                return None  # its POST may be enqueueing it right now
            if status is not None and status not in FINALIZE_ENDED:
                return None  # healthy: waiting for its shards, or finalizing
            if status is not None:  # the finalize step ended without ending the job (its worker was lost)
                tries = int(self.redis.incr(f"dexfactory:job:{job_id}:recoveries"))
                if tries > self.settings.max_recoveries:
                    self.fail(record, [f"the finalize step ended {status.value} without ending the job {tries} times"])
                    return "failed"
            done = frozenset(progress_from_store(self.store, record))
            self.queue.submit(record, skip_shards=done)
            return "resubmitted"
