"""Queue orchestration on Redis + RQ: a job becomes one RQ job per shard on ``sim`` and a finalize job that
depends on all of them; a policy becomes one training job on ``rl``.

Tasks are enqueued by dotted path, so the API never imports the simulator or torch. RQ job ids derive from
the job id, so cancelling or inspecting needs nothing but the job record. The finalize job depends on the
shards with ``allow_failure``: it runs once every shard has succeeded or used up its retries, and it is the
one place that decides whether the job succeeded.
"""

from __future__ import annotations

from typing import Any

from redis import Redis
from rq import Queue, Retry
from rq.exceptions import NoSuchJobError
from rq.job import Dependency, Job, JobStatus

from dexfactory.jobs.progress import mark_cancelled
from dexfactory.jobs.record import JobRecord
from dexfactory.settings import Settings

SIM_QUEUE = "sim"
RL_QUEUE = "rl"
SHARD_TASK = "services.sim_worker.tasks.run_shard_task"
FINALIZE_TASK = "services.sim_worker.tasks.finalize_task"
TRAIN_TASK = "services.rl_trainer.worker.train_policy"
#: RQ states of a job that has not started: cancelling removes these from the queue.
PENDING = frozenset({JobStatus.QUEUED, JobStatus.DEFERRED, JobStatus.SCHEDULED})
#: RQ states of a finalize job that has ended (whether or not it ended its job's record).
FINALIZE_ENDED = frozenset({JobStatus.FINISHED, JobStatus.FAILED, JobStatus.STOPPED, JobStatus.CANCELED})


def shard_task_id(job_id: str, shard_index: int) -> str:
    return f"{job_id}-shard-{shard_index:05d}"


def finalize_task_id(job_id: str) -> str:
    return f"{job_id}-finalize"


def train_task_id(policy_id: str) -> str:
    return f"{policy_id}-train"


class JobQueue:
    """Puts jobs and policies on the queues and takes them off again."""

    def __init__(self, redis: Redis, settings: Settings) -> None:
        self.redis, self.settings = redis, settings
        self.sim = Queue(SIM_QUEUE, connection=redis)
        self.rl = Queue(RL_QUEUE, connection=redis)

    def submit(self, record: JobRecord, skip_shards: frozenset[int] = frozenset()) -> None:
        """Enqueue the job's shards (except ``skip_shards``, finished in the store) and its finalize job.

        Idempotent, so a submission cut short can simply be repeated: a shard that already has an RQ job is
        not enqueued again, and neither is a finalize job that can still run."""
        s = self.settings
        retry = Retry(max=s.shard_retries) if s.shard_retries else None
        ids = [shard_task_id(record.job_id, i) for i in range(record.spec.num_shards)]
        finalize = finalize_task_id(record.job_id)
        known = {j.id for j in Job.fetch_many([*ids, finalize], connection=self.redis) if j is not None}
        queued = [
            Queue.prepare_data(
                SHARD_TASK,
                args=(record.job_id, index),
                job_id=ids[index],
                timeout=s.shard_timeout_s,
                retry=retry,
                result_ttl=s.progress_ttl_s,
                failure_ttl=s.progress_ttl_s,
                description=f"{record.job_id} shard {index}",
            )
            for index in range(record.spec.num_shards)
            if index not in skip_shards and ids[index] not in known
        ]
        with self.redis.pipeline() as pipe:
            self.sim.enqueue_many(queued, pipeline=pipe)
            pipe.execute()
        if finalize in known and Job.fetch(finalize, connection=self.redis).get_status() not in FINALIZE_ENDED:
            return
        pending = [ids[i] for i in range(record.spec.num_shards) if i not in skip_shards]
        # After the shards, through RQ's own dependency set-up (WATCH/MULTI), so a shard that has already
        # finished or failed by now counts as met.
        self.sim.enqueue_call(
            FINALIZE_TASK,
            args=(record.job_id,),
            job_id=finalize,
            timeout=s.finalize_timeout_s,
            retry=Retry(max=1),
            depends_on=Dependency(jobs=pending, allow_failure=True, enqueue_at_front=True) if pending else None,
            result_ttl=s.progress_ttl_s,
            failure_ttl=s.progress_ttl_s,
            description=f"{record.job_id} finalize",
        )

    def cancel(self, record: JobRecord) -> int:
        """Remove the job's pending shards and its finalize job; running shards see the cancel flag after
        their current rollout. Returns how many shards were removed before they started."""
        mark_cancelled(self.redis, record.job_id, self.settings.progress_ttl_s)
        removed = 0
        ids = [shard_task_id(record.job_id, i) for i in range(record.spec.num_shards)]
        for job in Job.fetch_many([*ids, finalize_task_id(record.job_id)], connection=self.redis):
            if job is None:
                continue
            try:
                if job.get_status(refresh=True) in PENDING:
                    job.cancel(enqueue_dependents=False)
                    removed += job.id != finalize_task_id(record.job_id)
            except NoSuchJobError:  # expired or removed meanwhile
                continue
        return removed

    def submit_training(self, policy_id: str, spec: dict[str, Any]) -> None:
        self.rl.enqueue(
            TRAIN_TASK,
            policy_id,
            spec,
            job_id=train_task_id(policy_id),
            job_timeout=self.settings.rl_timeout_s,
            result_ttl=self.settings.progress_ttl_s,
            failure_ttl=self.settings.progress_ttl_s,
            description=f"train {policy_id}",
        )

    def depths(self) -> dict[str, int]:
        """Waiting entries per queue (for /metrics)."""
        return {q.name: q.count for q in (self.sim, self.rl)}
