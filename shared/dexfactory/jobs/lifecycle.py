"""A generation job from its POST to its end: the one module that writes the services' job records.

- ``create`` (POST /jobs): claim the Idempotency-Key, check what only the server can, write the job's
  markers and record, enqueue its shards and finalize step. When it returns, the job is durable.
- ``cancel`` (POST /jobs/{id}/cancel), and ``claim_finalize`` / ``succeed`` / ``fail`` (the finalize
  task): ordered by the job's transition lock and the store's finalizing marker, so a cancel either wins
  before finalize starts writing the dataset or is refused.
- ``sweep`` (a thread of every worker): the store is the truth and Redis may be lost, so every active job
  (a marker under ``active-jobs/``) whose finalize step is missing, or ended without ending the job, gets
  what is missing enqueued again; a killed worker's job is handed back to its queue by RQ's own
  abandoned-job cleanup, run here every pass. Trainings, BC runs and evaluations
  (``services.worker.RUN_TASKS``) have a marker under ``active-runs/`` (naming their record) while a worker
  runs them and a Redis key that worker renews with its heartbeat: a marker whose key has lapsed (looked at
  twice, ``RUN_RECHECK_S`` apart, so a Redis flush the next heartbeat repairs is not taken for a death)
  means its worker died, and its record, if still queued or running, is failed with that said.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from redis import Redis
from redis.exceptions import RedisError
from rq.registry import StartedJobRegistry

from dexfactory.datasets import layout
from dexfactory.datasets.spec import AUTO_POLICY, DatasetTarget, GenerationSpec, spec_digest
from dexfactory.distributions import LibraryObjects
from dexfactory.jobs.idempotency import IdempotencyKeys
from dexfactory.jobs.locks import renewed_lock, transition_lock
from dexfactory.jobs.progress import ShardState, progress_from_store, read_shard_states, shard_errors, summarize
from dexfactory.jobs.queue import FINALIZE_ENDED, JobQueue
from dexfactory.jobs.quota import Quota, tenant_quota
from dexfactory.jobs.record import JOBS, JobNotFoundError, JobProgress, JobRecord, JobResult, load_job, now, save_job
from dexfactory.jobs.redis_keys import SWEEP_DUE, SWEEP_LOCK, recoveries_key, run_alive_key
from dexfactory.objects.library import ObjectRefError, resolve_objects
from dexfactory.rl.policy_record import REFERENCE, default_policy_for, tenant_policy
from dexfactory.runs import ENDED, RunKind, RunStatus, fail_if_active, run_age_s
from dexfactory.settings import Settings
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

log = logging.getLogger(__name__)

#: Seconds after which a job with no finalize step queued counts as abandoned by its POST (which has long
#: timed out by then): the sweep takes it up.
SWEEP_GRACE_S = 15.0
#: Markers of the trainings, BC runs and evaluations a worker is running now (``active-runs/<task id>``).
ACTIVE_RUNS = "active-runs/"
#: Seconds between the two looks that find a run's liveness key missing before its record is failed, and
#: the least age of a marker the sweep judges (its worker sets the key just before writing it).
RUN_RECHECK_S = 5.0


def run_marker_key(task_id: str) -> str:
    return f"{ACTIVE_RUNS}{task_id}"


def run_marker(task: str, kind: RunKind[Any], run_id: str, at: float) -> dict[str, Any]:
    """The marker of a run a worker started at ``at`` (epoch seconds): where its record is and what it is
    called, so the sweep can fail it without knowing its kind."""
    return {"task": task, "id": run_id, "at": at, "record": kind.key(run_id), "noun": kind.noun}


class JobRejectedError(ValueError):
    """The request cannot make a job: ``field`` (a path in the body, or a header) and what to do."""

    def __init__(self, field: tuple[str | int, ...], message: str, value: object, where: str = "body") -> None:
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
class JobView:
    """A job as it stands: the record's state (``running`` derived from the shards) and live progress."""

    state: RunStatus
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


class Jobs:
    """The jobs of one factory: its Redis, object store, queues and settings."""

    def __init__(self, redis: Redis, store: ObjectStore, queue: JobQueue, settings: Settings) -> None:
        self.redis, self.store, self.queue, self.settings = redis, store, queue, settings
        self.keys = IdempotencyKeys(redis, "job", settings.idempotency_ttl_s)

    # -- create -----------------------------------------------------------------------------------------
    def create(self, tenant: str, spec: GenerationSpec, idempotency_key: str | None = None) -> tuple[JobRecord, bool]:
        """Make the job durable and queue it; returns the record and whether it is a replay of an earlier
        request with the same Idempotency-Key (and body)."""
        digest = spec_digest(spec)
        if idempotency_key is None:
            return self._make(JOBS.new_id(), tenant, spec, digest), False
        return self.keys.create(
            tenant,
            idempotency_key,
            digest,
            make=lambda job_id: self._make(job_id, tenant, spec, digest, idempotency_key),
            find=lambda job_id: self._find(tenant, job_id),
            durable=lambda: self._durable_claim(tenant, idempotency_key),
        )

    def _make(self, job_id: str, tenant: str, spec: GenerationSpec, digest: str, key: str | None = None) -> JobRecord:
        spec = self._checked(tenant, resolved(spec, job_id))
        # Under the tenant's lock until the job counts as active, so two requests cannot both take its last place.
        with tenant_quota(self.redis, "jobs", tenant, self._quotas(tenant, spec), self.settings.busy_retry_after_s):
            self._check_no_other_writer(tenant, spec, job_id)  # under the lock: two requests cannot both pass it
            try:
                t = now()
                record = JobRecord(
                    job_id=job_id, tenant=tenant, spec=spec, request_hash=digest, idempotency_key=key,
                    created_at=t, updated_at=t,
                )  # fmt: skip
                # The markers first, so the sweep, the listing and a replay after a Redis loss see every record.
                self.store.put_json(layout.active_job_key(job_id), {"job_id": job_id})
                self.store.put_json(layout.tenant_marker_key(tenant, "jobs", job_id), {"job_id": job_id})
                if key is not None:
                    self.store.put_json(self._claim_marker(tenant, key), {"id": job_id, "request_hash": digest})
                save_job(self.store, record)
            except BaseException:
                if key is not None:
                    self._forget_durable_claim(tenant, key, job_id)
                raise
            try:  # the record before the queue entries, so a shard always finds its job
                self.queue.submit(record)
            except RedisError:  # the job is durable: the sweep queues it once Redis answers again
                log.warning("job %s is stored but not queued (Redis unavailable); the sweep will queue it", job_id)
        return record

    def _find(self, tenant: str, job_id: str) -> JobRecord | None:
        try:
            return self.get(tenant, job_id)
        except JobNotFoundError:
            return None

    @staticmethod
    def _claim_marker(tenant: str, key: str) -> str:
        return layout.idempotency_key_marker(tenant, hashlib.sha256(key.encode()).hexdigest())

    def _durable_claim(self, tenant: str, key: str) -> dict[str, Any] | None:
        """The store's copy of the key's claim (what a lost Redis forgot), unless older than the key's lifetime."""
        try:
            claim: dict[str, Any] = self.store.get_json(self._claim_marker(tenant, key))
        except ObjectNotFoundError:
            return None
        return None if run_age_s(claim["id"]) > self.settings.idempotency_ttl_s else claim

    def _forget_durable_claim(self, tenant: str, key: str, job_id: str) -> None:
        """After a POST failed: the store's claim goes unless the record was written after all (a write that
        timed out but happened: the client's retry then replays the job)."""
        try:
            if not self.store.exists(JOBS.key(job_id)):
                self.store.delete(self._claim_marker(tenant, key))
        except Exception:  # the store is failing: a retry finds the claim stale after CLAIM_GRACE_S
            log.warning("job %s: could not remove the Idempotency-Key's store claim", job_id, exc_info=True)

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
        attempts = spec.num_trajectories * spec.max_attempts_per_trajectory
        if attempts > s.max_attempts_per_job:
            raise JobRejectedError(
                ("max_attempts_per_trajectory",),
                f"{spec.num_trajectories} trajectories × {spec.max_attempts_per_trajectory} attempts each make "
                f"{attempts} attempts; this server allows at most {s.max_attempts_per_job} per job "
                "(max_attempts_per_job): ask for fewer trajectories or attempts",
                spec.max_attempts_per_trajectory,
            )
        if isinstance(spec.object_distribution, LibraryObjects):
            spec = self._with_library_objects(tenant, spec, spec.object_distribution)
        if spec.policy != REFERENCE:
            problem = self._policy_problem(tenant, spec)
            if problem:
                raise JobRejectedError(("policy",), problem, spec.policy)
        dataset = layout.dataset_prefix(layout.tenant_dataset_id(tenant, spec.target.id)) + layout.MANIFEST_PATH
        if not spec.target.append and self.store.exists(dataset):
            raise JobConflictError(
                f"dataset {spec.target.id!r} already exists; set dataset.append=true to add to it, or pick another id"
            )
        self._check_backlog(tenant, spec.num_shards)  # last: a request that cannot succeed is told so at once
        return spec

    def _with_library_objects(self, tenant: str, spec: GenerationSpec, library: LibraryObjects) -> GenerationSpec:
        """The spec with its library objects resolved to their content: the job grasps what the tenant
        imported, even if an object is deleted meanwhile."""
        try:
            resolved_library = resolve_objects(self.store, tenant, library)
        except ObjectRefError as error:
            where = ("object_distribution", "objects", error.index, "id")
            raise JobRejectedError(where, str(error), error.object_id) from error
        return spec.model_copy(update={"object_distribution": resolved_library})

    def _check_no_other_writer(self, tenant: str, spec: GenerationSpec, job_id: str) -> None:
        """409 while another of the tenant's jobs, queued and not yet ended, writes the same dataset and either
        of the two makes it new (no append): whichever finalized second would fail after running in full.
        Jobs that both append may share a dataset (their finalize steps take turns)."""
        target = spec.target
        for other, appends in sorted(self.queue.dataset_writers(tenant, target.id).items()):
            if other == job_id or (appends and target.append):
                continue
            try:
                if load_job(self.store, other).state in ENDED:  # ended; its entry is going
                    continue
            except JobNotFoundError:  # its POST failed before the record
                continue
            if appends:
                raise JobConflictError(
                    f"job {other}, still queued or running, appends to dataset {target.id!r}, which this job "
                    "would make new: set dataset.append=true to add to it as well, or pick another id"
                )
            raise JobConflictError(
                f"job {other}, still queued or running, makes dataset {target.id!r}: once it has ended, add to "
                "the dataset with dataset.append=true, or pick another id"
            )

    def _quotas(self, tenant: str, spec: GenerationSpec) -> list[Quota]:
        s = self.settings
        return [
            Quota("jobs are queued or running", "max_active_jobs_per_tenant", s.max_active_jobs_per_tenant,
                  lambda: self.queue.active_jobs(tenant)),
            Quota("trajectories are still pending", "max_pending_trajectories_per_tenant",
                  s.max_pending_trajectories_per_tenant, lambda: self.queue.pending_trajectories(tenant),
                  adding=spec.num_trajectories, advice="retry later, or ask for fewer trajectories"),
        ]  # fmt: skip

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
        record = tenant_policy(self.store, spec.policy, tenant)  # the tenant's own, or the shipped default
        if record is None:
            return f"no policy {spec.policy!r}; use 'reference', 'auto' or the id of a trained policy"
        problem = record.not_trained() or record.mismatch(spec.scene.hand, spec.timing)
        return f"policy {spec.policy!r} cannot generate this job: {problem}" if problem else None

    # -- read -------------------------------------------------------------------------------------------
    def get(self, tenant: str, job_id: str) -> JobRecord:
        """The tenant's job (another tenant's job does not exist for this one)."""
        record = load_job(self.store, job_id)
        if record.tenant != tenant:
            raise JobNotFoundError(f"no job {job_id!r}")
        return record

    def view(self, record: JobRecord, *, fresh: bool = False) -> JobView:
        """``fresh``: the job was created just now, so no shard has a state to look up yet."""
        if record.state in ENDED and record.progress is not None:
            return JobView(record.state, record.progress, record.errors)
        states = {} if fresh else self._shard_states(record)
        running = record.state == RunStatus.queued and bool(states)
        state = RunStatus.running if running else record.state
        return JobView(state, summarize(record, states), record.errors or shard_errors(states))

    def _shard_states(self, record: JobRecord) -> dict[int, ShardState]:
        # Redis holds them while shards run; after a Redis loss the store's shard records tell.
        return read_shard_states(self.redis, record.job_id) or progress_from_store(self.store, record)

    # -- transitions ------------------------------------------------------------------------------------
    def cancel(self, tenant: str, job_id: str) -> JobRecord:
        """Cancel a job before its finalize step claims it; after that it ends on its own (a conflict)."""
        record = self.get(tenant, job_id)
        if record.state in ENDED:  # no lock for the common refusal
            raise JobConflictError(f"job {job_id} has already {record.state.value}")
        with transition_lock(self.redis, job_id):  # the finalize step takes it too before it starts writing
            record = load_job(self.store, job_id)
            if record.state in ENDED:
                raise JobConflictError(f"job {job_id} has already {record.state.value}")
            if self.store.exists(layout.finalizing_key(job_id)):
                raise JobConflictError(
                    f"job {job_id} is being finalized (its dataset is being written) and can no longer be "
                    "cancelled; it ends on its own"
                )
            cancelled = self._end(record, RunStatus.cancelled)  # first: shards of an ended job do nothing
        try:
            self.queue.cancel(cancelled)
        except RedisError:  # the record says cancelled: whatever still runs stops at its next look
            log.warning("job %s is cancelled but its queue entries could not be removed", job_id, exc_info=True)
        return cancelled

    def claim_finalize(self, record: JobRecord) -> bool:
        """Mark the job as finalizing, unless it has ended first (the transition lock orders the two)."""
        with transition_lock(self.redis, record.job_id):
            if load_job(self.store, record.job_id).state in ENDED:
                return False
            self.store.put_json(layout.finalizing_key(record.job_id), {"at": time.time()})
            return True

    def succeed(self, record: JobRecord, result: JobResult) -> JobRecord:
        return self._end(record, RunStatus.succeeded, result=result)

    def fail(self, record: JobRecord, errors: list[str]) -> JobRecord:
        return self._end(record, RunStatus.failed, errors=errors)

    def _end(self, record: JobRecord, state: RunStatus, **changes: Any) -> JobRecord:
        """Write the job's final record with a progress snapshot (unless it has ended already: the first
        end stands), then retire it from the queue's books and the sweep's."""
        latest = load_job(self.store, record.job_id)
        if latest.state not in ENDED:
            states = self._shard_states(latest)
            errors = changes.pop("errors", None) or shard_errors(states)
            latest = latest.with_state(state, progress=summarize(latest, states), errors=errors, **changes)
            save_job(self.store, latest)
        self.queue.forget(latest)
        self.redis.delete(recoveries_key(latest.job_id))
        self.store.delete(layout.active_job_key(latest.job_id))
        return latest

    # -- recovery ---------------------------------------------------------------------------------------
    def sweep(self) -> dict[str, int]:
        """One recovery pass, unless another process made one within the sweep interval or is making one
        now. Returns what it did."""
        done = {"resubmitted": 0, "failed": 0, "retired": 0, "runs_failed": 0}
        interval_ms = max(1, round(self.settings.sweep_interval_s * 1000))
        if not self.redis.set(SWEEP_DUE, b"1", nx=True, px=interval_ms):
            return done
        with renewed_lock(self.redis, SWEEP_LOCK, 30, wait_s=0) as held:
            if not held:  # a longer pass of another process is still running
                return done
            for queue in (self.queue.sim, self.queue.rl, self.queue.bc):  # a dead worker's job: retried or failed
                StartedJobRegistry(queue=queue).cleanup()
            try:
                done["runs_failed"] = self._recover_runs()
            except Exception:  # the store failing: the next pass tries again
                log.exception("recovering trainings failed; the next pass tries again")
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

    def _recover_runs(self) -> int:
        """Fail the records of the runs whose worker died (see the module's docstring); returns how many."""
        markers: dict[str, dict[str, Any]] = {}
        for key in self.store.list(ACTIVE_RUNS):
            task_id = key.removeprefix(ACTIVE_RUNS)
            try:
                markers[task_id] = self.store.get_json(key)
            except ObjectNotFoundError:  # its run just ended
                continue
        stale = [t for t, m in markers.items() if time.time() - float(m.get("at", 0)) >= RUN_RECHECK_S]
        dead = [t for t in stale if not self.redis.exists(run_alive_key(t))]
        if not dead:
            return 0
        time.sleep(RUN_RECHECK_S)  # a flushed Redis gets its keys back with the next heartbeats
        failed = 0
        for task_id in dead:
            if self.redis.exists(run_alive_key(task_id)) or not self.store.exists(run_marker_key(task_id)):
                continue
            marker = markers[task_id]
            try:
                failed += self._fail_lost_run(marker)
            except Exception:
                log.exception("failing the lost run %s failed; the next pass tries again", task_id)
                continue
            self.store.delete(run_marker_key(task_id))
        return failed

    def _fail_lost_run(self, marker: dict[str, Any]) -> int:
        """End a lost run's record ``failed`` if it is still queued or running; 1 if it did. The marker
        says where the record is and what the run is called (``services.worker`` writes it)."""
        run_id, noun = str(marker.get("id")), str(marker.get("noun", "run"))
        since = datetime.fromtimestamp(float(marker["at"]), UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
        error = (
            f"the worker running this {noun} (since {since}) was lost (killed or crashed) before it ended; "
            "nothing runs it any more: submit it again"
        )
        if "record" not in marker or not fail_if_active(self.store, str(marker["record"]), error):
            return 0
        log.warning("sweep: %s %s failed: its worker was lost", noun, run_id)
        return 1

    def _recover(self, job_id: str) -> str | None:
        with transition_lock(self.redis, job_id):
            # The finalize step's state first: it ends its record before RQ marks it ended, so a record read
            # after it is never older than the state says.
            status = self.queue.finalize_status(job_id)
            if status is not None and status not in FINALIZE_ENDED:
                return None  # healthy: waiting for its shards, or finalizing
            try:
                record = load_job(self.store, job_id)
            except JobNotFoundError:
                gone = not self.store.exists(JOBS.key(job_id))  # not merely unreadable here
                if gone and run_age_s(job_id) > SWEEP_GRACE_S:  # its POST died before the record
                    self.store.delete(layout.active_job_key(job_id))
                return None
            if record.state in ENDED:  # its end was written, the marker not yet removed
                self._end(record, record.state)
                return "retired"
            if status is None and (run_age_s(job_id) < SWEEP_GRACE_S or self._finalizing_recently(job_id)):
                return None  # its POST may be enqueueing it, or a finalize Redis forgot may still be running
            if status is not None:  # the finalize step ended without ending the job (its worker was lost)
                tries = int(self.redis.incr(recoveries_key(job_id)))
                self.redis.expire(recoveries_key(job_id), self.settings.progress_ttl_s)
                if tries > self.settings.max_recoveries:
                    self.fail(record, [f"the finalize step ended {status.value} without ending the job {tries} times"])
                    return "failed"
            done = frozenset(progress_from_store(self.store, record))
            self.queue.submit(record, skip_shards=done)
            return "resubmitted"

    def _finalizing_recently(self, job_id: str) -> bool:
        """Whether a finalize step claimed the job less than its timeout ago."""
        try:
            claimed_at = float(self.store.get_json(layout.finalizing_key(job_id))["at"])
        except ObjectNotFoundError:
            return False
        return time.time() - claimed_at < self.settings.finalize_timeout_s
