"""The queues on Redis + RQ: a job is one RQ job per shard on ``sim`` plus a finalize job that depends on all
of them; a policy is one training job on ``rl``; a BC run one on ``bc``.

Tasks have names here (``SHARD_TASK``, …); the services give the queue the function each name runs
(``tasks``: name → dotted path, ``services.tasks``), so neither the library nor the API imports a worker. Only
ids travel: every task reads its spec from its record in the store. RQ job ids derive from
the job id, so cancelling or inspecting needs nothing but the job record. The finalize job depends on the
shards with ``allow_failure``: it runs once every shard has succeeded or used up its retries, and it is the
one place that decides whether the job succeeded. Beside RQ's keys, a set per tenant (and one for all)
holds the shards not yet done, a hash per tenant their trajectories, and a set per tenant its jobs not yet
ended: what ``POST /jobs``'s backpressure and quotas count.

Fair scheduling: every shard carries RQ's rate limit keyed by its tenant (``RateLimit``): at most
``tenant_shard_concurrency`` of one tenant's shards are on the queue or running; the rest wait in RQ's
rate-limited set and move onto the queue, oldest first, as the tenant's earlier shards end (RQ's worker
frees the slot; its maintenance frees the slot of a killed one). So a tenant's 100,000-trajectory job holds
a bounded stretch of the FIFO ``sim`` queue, and another tenant's shards queue right behind that stretch
instead of behind the whole job: the tenants' shards interleave.
"""

from __future__ import annotations

from collections.abc import Mapping

from redis import Redis
from rq import Queue, Retry
from rq.exceptions import NoSuchJobError
from rq.job import Dependency, Job, JobStatus
from rq.rate_limit import RateLimit

from dexfactory.jobs.progress import mark_cancelled
from dexfactory.jobs.record import JobRecord
from dexfactory.jobs.redis_keys import (
    ALL_PENDING_SHARDS,
    bc_cancel_key,
    evaluation_cancel_key,
    tenant_active_jobs,
    tenant_active_targets,
    tenant_pending_shards,
    tenant_pending_trajectories,
)
from dexfactory.settings import Settings

SIM_QUEUE = "sim"
RL_QUEUE = "rl"
BC_QUEUE = "bc"
SHARD_TASK, FINALIZE_TASK, TRAIN_TASK, BC_TASK, EVALUATION_TASK = "shard", "finalize", "train", "bc", "evaluation"
OBJECT_TASK = "object"
TASK_NAMES = frozenset({SHARD_TASK, FINALIZE_TASK, TRAIN_TASK, BC_TASK, EVALUATION_TASK, OBJECT_TASK})
#: RQ states of a job that has not started: cancelling removes these from the queue.
PENDING = frozenset({JobStatus.QUEUED, JobStatus.DEFERRED, JobStatus.SCHEDULED, JobStatus.RATE_LIMITED})
#: RQ states of a finalize job that has ended (whether or not it ended its job's record).
FINALIZE_ENDED = frozenset({JobStatus.FINISHED, JobStatus.FAILED, JobStatus.STOPPED, JobStatus.CANCELED})
#: Shards written to Redis per pipeline when a job is submitted.
ENQUEUE_BATCH = 500


def tenant_rate_limit_key(tenant: str) -> str:
    """The RQ rate-limit key every shard of the tenant's jobs shares (fair scheduling)."""
    return f"tenant:{tenant}"


def shard_task_id(job_id: str, shard_index: int) -> str:
    return f"{job_id}-shard-{shard_index:05d}"


def finalize_task_id(job_id: str) -> str:
    return f"{job_id}-finalize"


def train_task_id(policy_id: str) -> str:
    return f"{policy_id}-train"


def bc_task_id(run_id: str) -> str:
    return f"{run_id}-train"


def object_task_id(object_id: str) -> str:
    return f"object-{object_id}"


def evaluation_task_id(evaluation_id: str) -> str:
    return f"{evaluation_id}-evaluate"


class JobQueue:
    """Puts jobs and runs on the queues and takes them off again.

    :param tasks: the function each task name runs, as RQ imports it (dotted path; ``services.tasks``)."""

    def __init__(self, redis: Redis, settings: Settings, tasks: Mapping[str, str]) -> None:
        if missing := TASK_NAMES - set(tasks):
            raise ValueError(f"no function given for the tasks {sorted(missing)}")
        self.redis, self.settings, self.tasks = redis, settings, dict(tasks)
        self.sim = Queue(SIM_QUEUE, connection=redis)
        self.rl = Queue(RL_QUEUE, connection=redis)
        self.bc = Queue(BC_QUEUE, connection=redis)

    def submit(self, record: JobRecord, skip_shards: frozenset[int] = frozenset()) -> None:
        """Enqueue the job's shards (except ``skip_shards``, finished in the store) and its finalize job.

        Idempotent, so a submission cut short can simply be repeated: a shard that already has an RQ job is
        not enqueued again, and neither is a finalize job that can still run."""
        s, job_id = self.settings, record.job_id
        ids = [shard_task_id(job_id, i) for i in range(record.spec.num_shards)]
        todo = [i for i in range(record.spec.num_shards) if i not in skip_shards]
        finalize = finalize_task_id(job_id)
        known = {j.id: j for j in Job.fetch_many([*ids, finalize], connection=self.redis) if j is not None}
        fair = RateLimit(tenant_rate_limit_key(record.tenant), s.tenant_shard_concurrency)
        shards = [
            self.sim.create_job(
                self.tasks[SHARD_TASK], args=(job_id, i), job_id=ids[i], timeout=s.shard_timeout_s,
                # A retried shard (its worker died, or it failed) goes first: it had its turn in the queue.
                retry=Retry(max=s.shard_retries, enqueue_at_front=True) if s.shard_retries else None, rate_limit=fair,
                description=f"{job_id} shard {i}", result_ttl=s.progress_ttl_s, failure_ttl=s.progress_ttl_s,
            )
            for i in todo
            if ids[i] not in known
        ]  # fmt: skip
        batch = []
        if finalize not in known or known[finalize].get_status() in FINALIZE_ENDED:
            batch.append(
                Queue.prepare_data(
                    self.tasks[FINALIZE_TASK], args=(job_id,), job_id=finalize, timeout=s.finalize_timeout_s,
                    retry=Retry(max=1),
                    depends_on=Dependency(jobs=[ids[i] for i in todo], allow_failure=True, enqueue_at_front=True)
                    if todo else None,
                    description=f"{job_id} finalize", result_ttl=s.progress_ttl_s, failure_ttl=s.progress_ttl_s,
                )
            )  # fmt: skip
        pending = [ids[i] for i in todo]
        with self.redis.pipeline(transaction=False) as pipe:
            pipe.sadd(tenant_active_jobs(record.tenant), job_id)
            target = record.spec.target
            pipe.hset(tenant_active_targets(record.tenant), job_id, f"{int(target.append)}:{target.id}")
            if pending:
                pipe.sadd(tenant_pending_shards(record.tenant), *pending)
                pipe.sadd(ALL_PENDING_SHARDS, *pending)
                targets = {ids[i]: record.spec.shard_target(i) for i in todo}
                pipe.hset(tenant_pending_trajectories(record.tenant), mapping=targets)  # type: ignore[arg-type]
            pipe.execute()
        # Rate-limited: each shard is saved as waiting and RQ's script fills the tenant's free places, in
        # pipelines of a few hundred (RQ's public enqueue_job would take two round trips per shard).
        for start in range(0, len(shards), ENQUEUE_BATCH):
            with self.redis.pipeline() as pipe:
                pipe.sadd(self.sim.redis_queues_keys, self.sim.key)
                for shard in shards[start : start + ENQUEUE_BATCH]:
                    self.sim._enqueue_rate_limited_job(shard, pipeline=pipe)
                pipe.execute()
        # RQ sets up the finalize job's dependencies with WATCH/MULTI, so a shard that has already finished
        # or failed by then counts as met.
        self.sim.enqueue_many(batch)

    def shard_done(self, record: JobRecord, shard_index: int) -> None:
        """A shard's output is in the store: it no longer counts against the backpressure limits."""
        shard = shard_task_id(record.job_id, shard_index)
        with self.redis.pipeline(transaction=False) as pipe:
            pipe.srem(tenant_pending_shards(record.tenant), shard)
            pipe.srem(ALL_PENDING_SHARDS, shard)
            pipe.hdel(tenant_pending_trajectories(record.tenant), shard)
            pipe.execute()

    def pending_shards(self, tenant: str) -> tuple[int, int]:
        """Shards not yet done: the tenant's, and everyone's."""
        with self.redis.pipeline(transaction=False) as pipe:
            pipe.scard(tenant_pending_shards(tenant))
            pipe.scard(ALL_PENDING_SHARDS)
            mine, everyone = pipe.execute()
        return int(mine), int(everyone)

    def pending_trajectories(self, tenant: str) -> int:
        """The tenant's trajectories in shards not yet done."""
        return sum(int(v) for v in self.redis.hvals(tenant_pending_trajectories(tenant)))

    def active_jobs(self, tenant: str) -> int:
        """The tenant's jobs queued and not yet ended."""
        return int(self.redis.scard(tenant_active_jobs(tenant)))

    def dataset_writers(self, tenant: str, dataset_id: str) -> dict[str, bool]:
        """The tenant's jobs queued and not yet ended that write ``dataset_id``: job id → whether it appends."""

        def text(value: bytes | str) -> str:
            return value.decode() if isinstance(value, bytes) else value

        writers = {}
        for job_id, value in self.redis.hgetall(tenant_active_targets(tenant)).items():
            append, _, target = text(value).partition(":")
            if target == dataset_id:
                writers[text(job_id)] = append == "1"
        return writers

    def forget(self, record: JobRecord) -> None:
        """The job has ended: none of its shards is pending any more, and it no longer counts as active."""
        ids = [shard_task_id(record.job_id, i) for i in range(record.spec.num_shards)]
        with self.redis.pipeline(transaction=False) as pipe:
            pipe.srem(tenant_pending_shards(record.tenant), *ids)
            pipe.srem(ALL_PENDING_SHARDS, *ids)
            pipe.hdel(tenant_pending_trajectories(record.tenant), *ids)
            pipe.srem(tenant_active_jobs(record.tenant), record.job_id)
            pipe.hdel(tenant_active_targets(record.tenant), record.job_id)
            pipe.execute()

    def finalize_status(self, job_id: str) -> JobStatus | None:
        """The finalize job's RQ state; None when Redis has no such job (lost, or never queued)."""
        try:
            return Job.fetch(finalize_task_id(job_id), connection=self.redis).get_status(refresh=False)
        except NoSuchJobError:
            return None

    def cancel(self, record: JobRecord) -> None:
        """Remove the job's pending shards and its finalize job; running shards see the cancel flag after
        their current rollout."""
        mark_cancelled(self.redis, record.job_id, self.settings.progress_ttl_s)
        finalize = finalize_task_id(record.job_id)
        ids = [shard_task_id(record.job_id, i) for i in range(record.spec.num_shards)]
        for job in Job.fetch_many([*ids, finalize], connection=self.redis):
            if job is None:
                continue
            try:
                if job.get_status(refresh=True) in PENDING:
                    job.cancel(enqueue_dependents=False)
            except NoSuchJobError:  # expired or removed meanwhile
                continue

    def submit_training(self, policy_id: str) -> None:
        """Queue a residual training on ``rl``; the trainer reads its spec from the policy's record."""
        self.rl.enqueue(
            self.tasks[TRAIN_TASK],
            policy_id,
            job_id=train_task_id(policy_id),
            job_timeout=self.settings.rl_timeout_s,
            result_ttl=self.settings.progress_ttl_s,
            failure_ttl=self.settings.progress_ttl_s,
            description=f"train {policy_id}",
        )

    def submit_bc(self, run_id: str) -> None:
        """Queue a BC run on ``bc``; the trainer reads everything else from the run's record."""
        self.bc.enqueue(
            self.tasks[BC_TASK],
            run_id,
            job_id=bc_task_id(run_id),
            job_timeout=self.settings.bc_timeout_s,
            result_ttl=self.settings.progress_ttl_s,
            failure_ttl=self.settings.progress_ttl_s,
            description=f"bc {run_id}",
        )

    def submit_evaluation(self, evaluation_id: str) -> None:
        """Queue a closed-loop evaluation on ``bc``; the worker reads its spec from the evaluation's record."""
        self.bc.enqueue(
            self.tasks[EVALUATION_TASK],
            evaluation_id,
            job_id=evaluation_task_id(evaluation_id),
            job_timeout=self.settings.evaluation_timeout_s,
            result_ttl=self.settings.progress_ttl_s,
            failure_ttl=self.settings.progress_ttl_s,
            description=f"evaluate {evaluation_id}",
        )

    def submit_object(self, object_id: str) -> None:
        """Queue a library object's import on ``sim`` (the worker with the simulator and its renderer)."""
        self.sim.enqueue(
            self.tasks[OBJECT_TASK],
            object_id,
            job_id=object_task_id(object_id),
            job_timeout=self.settings.object_timeout_s,
            result_ttl=self.settings.progress_ttl_s,
            failure_ttl=self.settings.progress_ttl_s,
            description=f"import {object_id}",
        )

    def cancel_bc(self, run_id: str) -> bool:
        """Set the run's cancel flag (a running trainer stops at its next look) and take its RQ job off the
        queue if it has not started. Returns whether it was taken off (it will never start)."""
        return self._cancel_task(bc_cancel_key(run_id), bc_task_id(run_id))

    def cancel_evaluation(self, evaluation_id: str) -> bool:
        """Set the evaluation's cancel flag (a running one stops after its current trial) and take its RQ job
        off the queue if it has not started. Returns whether it was taken off (it will never start)."""
        return self._cancel_task(evaluation_cancel_key(evaluation_id), evaluation_task_id(evaluation_id))

    def _cancel_task(self, flag: str, task_id: str) -> bool:
        self.redis.set(flag, b"1", ex=self.settings.progress_ttl_s)
        try:
            job = Job.fetch(task_id, connection=self.redis)
            if job.get_status(refresh=True) in PENDING:
                job.cancel()
                return True
        except NoSuchJobError:  # lost with Redis, or expired: the flag stops it should it come back
            pass
        return False

    def alive(self, task_ids: list[str]) -> list[bool]:
        """For each RQ job id, whether that job is queued or running (False: ended, or gone with Redis): what
        tells a record left ``queued`` or ``running`` by a lost worker from one that still holds a place."""
        if not task_ids:
            return []
        live = PENDING | {JobStatus.STARTED}
        jobs = Job.fetch_many(task_ids, connection=self.redis)
        return [job is not None and job.get_status(refresh=False) in live for job in jobs]

    def depths(self) -> dict[str, int]:
        """Waiting entries per queue (for /metrics)."""
        return {q.name: q.count for q in (self.sim, self.rl, self.bc)}
