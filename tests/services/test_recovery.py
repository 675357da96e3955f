"""The recovery sweep (``Jobs.sweep``): what a lost Redis, a killed worker or a lost finalize step leaves
behind is queued again, driven by the active-job markers in the store (real Redis and S3; each pass runs
when the test says)."""

import hashlib
import json
import time
from typing import Any

import dexfactory.jobs.lifecycle as lifecycle
import pytest
from dexfactory.datasets import layout
from dexfactory.jobs.lifecycle import Jobs
from dexfactory.jobs.queue import finalize_task_id, shard_task_id
from dexfactory.jobs.record import JOBS
from dexfactory.jobs.redis_keys import SWEEP_DUE, SWEEP_LOCK
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from redis import Redis
from redis.exceptions import ConnectionError as RedisConnectionError
from rq import Queue, SimpleWorker
from rq.job import Job, JobStatus
from rq.registry import StartedJobRegistry

from tests.services.conftest import auth, job_body


@pytest.fixture
def jobs(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> Jobs:
    monkeypatch.setattr(lifecycle, "SWEEP_GRACE_S", 0.0)  # the tests' jobs are milliseconds old
    jobs: Jobs = client.app.state.context.jobs  # type: ignore[attr-defined]
    return jobs


def sweep(jobs: Jobs) -> dict[str, int]:
    jobs.redis.delete(SWEEP_DUE)  # passes a test runs back to back
    return jobs.sweep()


def create(client: TestClient, **body: Any) -> str:
    response = client.post("/jobs", json=job_body(**{"num_trajectories": 12, **body}), headers=auth())
    assert response.status_code == 202, response.text
    job_id: str = response.json()["job_id"]
    return job_id


def queued_shards(redis: Redis) -> list[str]:
    return Queue("sim", connection=redis).job_ids


def finish_shard(s3_store: S3Store, job_id: str, index: int) -> None:
    s3_store.put_json(layout.shard_record_key(job_id, index), {"target": 4, "attempted": 5, "accepted": 4})


def test_a_healthy_job_is_left_alone(client: TestClient, jobs: Jobs, redis_db: Redis) -> None:
    job_id = create(client)
    assert sweep(jobs) == {"resubmitted": 0, "failed": 0, "retired": 0, "runs_failed": 0}
    assert queued_shards(redis_db) == [shard_task_id(job_id, i) for i in range(3)]


def test_after_redis_is_flushed_a_job_is_queued_again_minus_its_finished_shards(
    client: TestClient, jobs: Jobs, s3_store: S3Store, redis_db: Redis
) -> None:
    job_id = create(client)
    finish_shard(s3_store, job_id, 1)
    redis_db.flushdb()
    assert sweep(jobs)["resubmitted"] == 1
    assert queued_shards(redis_db) == [shard_task_id(job_id, 0), shard_task_id(job_id, 2)]
    finalize = Job.fetch(finalize_task_id(job_id), connection=redis_db)
    assert finalize.get_status() == JobStatus.DEFERRED
    assert set(finalize.dependency_ids) == {shard_task_id(job_id, 0), shard_task_id(job_id, 2)}
    assert jobs.queue.pending_shards("alpha") == (2, 2)  # the backpressure books are rebuilt too
    assert sweep(jobs)["resubmitted"] == 0  # queued once
    seen = client.get(f"/jobs/{job_id}", headers=auth()).json()  # progress from the store's shard records
    assert (seen["progress"]["shards_done"], seen["progress"]["accepted"]) == (1, 4)


def test_a_killed_workers_shard_is_handed_back_within_a_heartbeat(
    client: TestClient, jobs: Jobs, redis_db: Redis
) -> None:
    """A worker that dies mid-shard stops renewing the shard's heartbeat; once it has expired the next sweep
    puts the shard back at the front of the queue, before the job's shards that never started (RQ's abandoned-
    job handling, counted as one of its retries)."""
    job_id = create(client)
    queue = Queue("sim", connection=redis_db)
    worker = SimpleWorker([queue], connection=redis_db)
    worker.register_birth()
    shard = queue.dequeue_any([queue], timeout=None, connection=redis_db)
    assert shard is not None
    job, _ = shard
    worker.prepare_execution(job)
    worker.prepare_job_execution(job, remove_from_intermediate_queue=True)  # started, as a worker does
    waiting = [shard_task_id(job_id, i) for i in (1, 2)]
    assert job.id in StartedJobRegistry(queue=queue).get_job_ids() and queued_shards(redis_db) == waiting
    # The worker is SIGKILLed: its heartbeat runs out (here: at once).
    execution = worker.execution
    assert execution is not None
    redis_db.zadd(StartedJobRegistry(queue=queue).key, {f"{job.id}:{execution.id}": 1})
    sweep(jobs)
    assert queued_shards(redis_db) == [shard_task_id(job_id, 0), *waiting]
    assert Job.fetch(job.id, connection=redis_db).retries_left == 0  # one of its retries used


def test_a_job_whose_finalize_worker_was_lost_is_retried_then_failed(
    client: TestClient, jobs: Jobs, s3_store: S3Store, redis_db: Redis
) -> None:
    job_id = create(client, num_trajectories=4)
    finish_shard(s3_store, job_id, 0)
    for attempt in range(jobs.settings.max_recoveries + 1):
        # The worker running finalize was killed on its last try: RQ marks it failed, the record stays queued.
        Job.fetch(finalize_task_id(job_id), connection=redis_db).set_status(JobStatus.FAILED)
        done = sweep(jobs)
        if attempt < jobs.settings.max_recoveries:
            assert done["resubmitted"] == 1
            assert Job.fetch(finalize_task_id(job_id), connection=redis_db).get_status() == JobStatus.QUEUED
            assert sweep(jobs)["resubmitted"] == 0  # a finalize that can still run is left alone
    assert done["failed"] == 1
    assert client.get(f"/jobs/{job_id}", headers=auth()).json()["state"] == "failed"
    record = s3_store.get_json(JOBS.key(job_id))
    assert record["state"] == "failed" and "without ending the job 3 times" in record["errors"][-1]
    assert not s3_store.exists(layout.active_job_key(job_id))  # no longer swept


def test_an_ended_job_and_an_orphan_marker_are_retired(
    client: TestClient, jobs: Jobs, s3_store: S3Store, monkeypatch: pytest.MonkeyPatch
) -> None:
    job_id = create(client)
    client.post(f"/jobs/{job_id}/cancel", headers=auth())
    assert not s3_store.exists(layout.active_job_key(job_id))  # a cancel retires it at once
    s3_store.put_json(layout.active_job_key(job_id), {"job_id": job_id})  # as if the cancel died before
    orphan = "job-000000000001-00000000"  # its POST died before writing the record
    s3_store.put_json(layout.active_job_key(orphan), {"job_id": orphan})
    assert sweep(jobs)["retired"] == 1
    assert list(s3_store.list(layout.ACTIVE_JOBS)) == []


def test_one_pass_at_a_time_and_one_per_interval(client: TestClient, jobs: Jobs, redis_db: Redis) -> None:
    create(client)
    redis_db.flushdb()
    redis_db.set(SWEEP_LOCK, b"another worker's", ex=60)  # another worker's pass is running, past an interval
    assert sweep(jobs)["resubmitted"] == 0
    redis_db.delete(SWEEP_LOCK)
    assert sweep(jobs)["resubmitted"] == 1
    redis_db.flushdb()
    assert jobs.sweep()["resubmitted"] == 1  # the flush took the interval's mark too
    assert jobs.sweep()["resubmitted"] == 0  # a pass was made within the interval: none now


def test_a_job_whose_queueing_failed_is_durable_and_queued_by_the_sweep(
    client: TestClient, jobs: Jobs, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Redis fails after the record was written: the client still gets its 202 (the job is durable), and
    the next sweep queues it."""

    def redis_down(*args: Any, **kwargs: Any) -> None:
        raise RedisConnectionError("Connection reset by peer")

    monkeypatch.setattr(jobs.queue, "submit", redis_down)
    job_id = create(client)
    assert queued_shards(redis_db) == []
    monkeypatch.undo()
    monkeypatch.setattr(lifecycle, "SWEEP_GRACE_S", 0.0)
    assert sweep(jobs)["resubmitted"] == 1
    assert queued_shards(redis_db) == [shard_task_id(job_id, i) for i in range(3)]


def test_a_cancel_whose_queue_cleanup_fails_still_ends_the_job(
    client: TestClient, jobs: Jobs, s3_store: S3Store, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The record is written first: a cancel cut short afterwards leaves a cancelled job, nothing pending,
    and shards that skip when they come up."""
    job_id = create(client, num_trajectories=8)

    def redis_down(record: Any) -> None:
        raise RedisConnectionError("Connection reset by peer")

    monkeypatch.setattr(jobs.queue, "cancel", redis_down)
    assert client.post(f"/jobs/{job_id}/cancel", headers=auth()).json()["state"] == "cancelled"
    assert jobs.queue.pending_shards("alpha") == (0, 0)
    assert sweep(jobs) == {"resubmitted": 0, "failed": 0, "retired": 0, "runs_failed": 0}
    assert s3_store.get_json(JOBS.key(job_id))["state"] == "cancelled"


def test_a_claim_whose_request_died_frees_its_key(client: TestClient, jobs: Jobs, redis_db: Redis) -> None:
    """A POST that died between claiming its key and writing the job (minutes ago): a retry with the key
    makes the job instead of waiting on it for the key's whole lifetime."""
    from dexfactory.datasets.spec import GenerationSpec, spec_digest

    dead = "job-" + format(int((time.time() - 120) * 1000), "012x") + "-00000000"
    body = job_body()
    digest = spec_digest(GenerationSpec.model_validate(body))
    stuck = "dexfactory:idempotency:job:alpha:" + hashlib.sha256(b"k-dead").hexdigest()
    redis_db.set(stuck, json.dumps({"id": dead, "request_hash": digest}), ex=3600)
    response = client.post("/jobs", json=body, headers={**auth(), "Idempotency-Key": "k-dead"})
    assert response.status_code == 202 and response.json()["job_id"] != dead
    assert "Idempotent-Replayed" not in response.headers


def test_a_shard_of_an_ended_job_frees_its_place(worker_settings: Any, client: TestClient, jobs: Jobs) -> None:
    from services.sim_worker.tasks import run_shard_task

    job_id = create(client, num_trajectories=4)
    record = jobs.get("alpha", job_id)
    jobs.fail(record, ["stopped by the test"])
    jobs.queue.submit(record)  # queued after its end (a late resubmission)
    assert jobs.queue.pending_shards("alpha") == (1, 1)
    assert run_shard_task(job_id, 0)["skipped"] == "job failed"
    assert jobs.queue.pending_shards("alpha") == (0, 0)


def test_the_sweep_leaves_a_job_whose_finalize_just_ended_it_alone(
    client: TestClient, jobs: Jobs, s3_store: S3Store, redis_db: Redis
) -> None:
    job_id = create(client, num_trajectories=4)
    record = jobs.get("alpha", job_id)
    jobs.fail(record, ["ended by its finalize step"])
    Job.fetch(finalize_task_id(job_id), connection=redis_db).set_status(JobStatus.FINISHED)
    assert sweep(jobs) == {"resubmitted": 0, "failed": 0, "retired": 0, "runs_failed": 0}
    assert jobs.queue.pending_shards("alpha") == (0, 0) and not redis_db.keys("*recoveries*")


def _policy_running(s3_store: S3Store, policy_id: str) -> None:
    from dexfactory.rl.policy_record import update_policy_record
    from dexfactory.rl.spec import TrainingSpec

    spec = TrainingSpec().model_dump(mode="json")
    update_policy_record(s3_store, policy_id, status="running", spec=spec, tenant="alpha")


def test_a_training_whose_worker_died_is_failed_not_left_running(
    jobs: Jobs, s3_store: S3Store, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run marker (written by the worker running a training) whose liveness key its heartbeat no longer
    renews: the sweep fails the record with a clear error, once, and retires the marker. A run whose key is
    renewed, or whose record ended on its own, is left alone."""
    from dexfactory.jobs.lifecycle import run_marker, run_marker_key
    from dexfactory.jobs.queue import TRAIN_TASK, train_task_id
    from dexfactory.jobs.redis_keys import run_alive_key
    from dexfactory.rl.policy_record import POLICIES, read_policy_record

    monkeypatch.setattr(lifecycle, "RUN_RECHECK_S", 0.05)
    for policy_id in ("pol-dead", "pol-alive", "pol-ended"):
        _policy_running(s3_store, policy_id)
        marker = run_marker(TRAIN_TASK, POLICIES, policy_id, time.time() - 60)
        s3_store.put_json(run_marker_key(train_task_id(policy_id)), marker)
    redis_db.set(run_alive_key(train_task_id("pol-alive")), b"worker-1", ex=10)
    from dexfactory.rl.policy_record import update_policy_record

    update_policy_record(s3_store, "pol-ended", status="succeeded")
    assert sweep(jobs)["runs_failed"] == 1
    dead = read_policy_record(s3_store, "pol-dead")
    assert dead is not None and dead.status == "failed" and dead.finished_at is not None
    assert dead.error is not None and "was lost (killed or crashed)" in dead.error and "submit it again" in dead.error
    assert read_policy_record(s3_store, "pol-alive").status == "running"  # type: ignore[union-attr]
    assert read_policy_record(s3_store, "pol-ended").status == "succeeded"  # type: ignore[union-attr]
    assert sorted(s3_store.list(lifecycle.ACTIVE_RUNS)) == [run_marker_key(train_task_id("pol-alive"))]
    assert sweep(jobs)["runs_failed"] == 0


def test_a_flushed_redis_is_not_taken_for_a_dead_trainer(
    jobs: Jobs, s3_store: S3Store, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The liveness key is gone (Redis flushed) but the worker's next heartbeat writes it again before the
    second look: the training goes on, its record untouched."""
    from dexfactory.jobs.lifecycle import run_marker, run_marker_key
    from dexfactory.jobs.queue import TRAIN_TASK, train_task_id
    from dexfactory.jobs.redis_keys import run_alive_key
    from dexfactory.rl.policy_record import POLICIES, read_policy_record

    _policy_running(s3_store, "pol-busy")
    task = train_task_id("pol-busy")
    s3_store.put_json(run_marker_key(task), run_marker(TRAIN_TASK, POLICIES, "pol-busy", time.time() - 60))
    real_sleep = time.sleep

    def heartbeat_meanwhile(seconds: float) -> None:
        redis_db.set(run_alive_key(task), b"worker-1", ex=10)
        real_sleep(0.01)

    monkeypatch.setattr(lifecycle.time, "sleep", heartbeat_meanwhile)
    assert sweep(jobs)["runs_failed"] == 0
    assert read_policy_record(s3_store, "pol-busy").status == "running"  # type: ignore[union-attr]
