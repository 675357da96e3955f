"""The sim worker's tasks on a real RQ worker (in-process, burst) and real Redis + S3: retries, the finalize
step's verdict, cancellation of a running shard, and progress that survives losing Redis."""

from collections.abc import Iterator

import pytest
from dexfactory.datasets import layout
from dexfactory.datasets.spec import GenerationSpec
from dexfactory.jobs.progress import JobCancelledError, ShardReporter, mark_cancelled, read_shard_states, summarize
from dexfactory.jobs.queue import JobQueue
from dexfactory.jobs.record import JobRecord, JobState, load_job, new_resource_id, now, save_job
from dexfactory.jobs.stack import settings_env
from dexfactory.settings import Settings, get_settings
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from redis import Redis
from rq import SimpleWorker

from tests.services.conftest import auth, job_body


@pytest.fixture
def worker_settings(settings: Settings, monkeypatch: pytest.MonkeyPatch) -> Iterator[Settings]:
    """The settings an in-process worker reads from its environment, as a deployed one would."""
    from services.sim_worker.context import worker_context

    for name, value in settings_env(settings).items():
        monkeypatch.setenv(name, value)
    get_settings.cache_clear()
    worker_context.cache_clear()
    yield settings
    get_settings.cache_clear()
    worker_context.cache_clear()


def make_record(tenant: str = "alpha", **spec: object) -> JobRecord:
    t = now()
    return JobRecord(
        job_id=new_resource_id("job"), tenant=tenant, spec=GenerationSpec.model_validate(job_body(**spec)),
        request_hash="test", created_at=t, updated_at=t,
    )  # fmt: skip


def test_failing_shards_are_retried_then_the_job_fails_with_their_errors(
    worker_settings: Settings, s3_store: S3Store, redis_db: Redis
) -> None:
    # A policy that vanished after the job was accepted: every try of every shard fails, before simulating.
    record = make_record(policy="vanished-policy")
    save_job(s3_store, record)
    JobQueue(redis_db, worker_settings).submit(record)
    SimpleWorker(["sim"], connection=redis_db).work(burst=True)
    states = read_shard_states(redis_db, record.job_id)
    assert [s.tries for s in states.values()] == [2, 2]  # 1 + shard_retries
    assert all(s.status == "failed" and "no policy 'vanished-policy'" in (s.error or "") for s in states.values())
    final = load_job(s3_store, record.job_id)
    assert final.state == JobState.failed and final.progress is not None and final.progress.shards_failed == 2
    assert len(final.errors) == 2 and final.errors[0].startswith("shard 0 (try 2): PolicyNotFoundError")


def test_a_cancelled_job_runs_no_shard(worker_settings: Settings, s3_store: S3Store, redis_db: Redis) -> None:
    record = make_record()
    save_job(s3_store, record)
    queue = JobQueue(redis_db, worker_settings)
    queue.submit(record)
    mark_cancelled(redis_db, record.job_id, 60)  # as if cancelled between dequeue and start
    from services.sim_worker.tasks import finalize_task, run_shard_task

    assert run_shard_task(record.job_id, 0) == {"shard_index": 0, "skipped": "job cancelled"}
    assert not s3_store.exists(layout.shard_record_key(record.job_id, 0))
    save_job(s3_store, record.with_state(JobState.cancelled))
    assert finalize_task(record.job_id)["state"] == "cancelled"
    assert load_job(s3_store, record.job_id).state == JobState.cancelled


def test_the_reporter_stops_a_running_shard_once_cancelled(redis_db: Redis) -> None:
    from dexfactory.datasets.shard import ShardProgress

    reporter = ShardReporter(redis_db, "job-x", 3, target=4, ttl_s=60)
    reporter(ShardProgress(3, attempted=1, accepted=1, target=4))
    assert read_shard_states(redis_db, "job-x")[3].accepted == 1
    mark_cancelled(redis_db, "job-x", 60)
    with pytest.raises(JobCancelledError):
        reporter(ShardProgress(3, attempted=2, accepted=1, target=4))
    reporter.stopped()
    assert read_shard_states(redis_db, "job-x")[3].status == "cancelled"


def test_a_retry_keeps_the_first_start_and_counts_tries(redis_db: Redis) -> None:
    first = ShardReporter(redis_db, "job-y", 0, target=4, ttl_s=60)
    first.failed(RuntimeError("boom"))
    second = ShardReporter(redis_db, "job-y", 0, target=4, ttl_s=60)
    assert second.state.tries == 2 and second.state.started_at == first.state.started_at
    assert second.state.error is None and second.state.status == "running"


def test_rate_and_eta() -> None:
    from dexfactory.jobs.progress import ShardState

    record = make_record(num_trajectories=12, shard_size=4)
    states = {
        0: ShardState(status="done", target=4, attempted=5, accepted=4, tries=1, started_at=100.0, updated_at=104.0),
        1: ShardState(status="running", target=4, attempted=3, accepted=2, tries=1, started_at=101.0, updated_at=105.0),
    }
    progress = summarize(record, states, now_s=106.0)
    assert (progress.shards_total, progress.shards_done, progress.shards_running) == (3, 1, 1)
    assert (progress.accepted, progress.attempted, progress.yield_) == (6, 8, 0.75)
    assert progress.rate_per_s == pytest.approx(1.0) and progress.eta_s == pytest.approx(6.0)
    assert summarize(record, {}).rate_per_s is None


def test_progress_survives_losing_redis(client: TestClient, s3_store: S3Store, redis_db: Redis) -> None:
    job = client.post("/jobs", json=job_body(num_trajectories=8, shard_size=4), headers=auth()).json()
    # Shard 0 finished (its record is in the store), then Redis was lost with everything in it.
    s3_store.put_json(
        layout.shard_record_key(job["job_id"], 0),
        {"target": 4, "attempted": 6, "accepted": 4, "episodes": [], "files": {}},
    )
    redis_db.flushdb()
    seen = client.get(f"/jobs/{job['job_id']}", headers=auth()).json()
    assert seen["state"] == "running"
    assert seen["progress"] == {**seen["progress"], "shards_done": 1, "accepted": 4, "attempted": 6, "target": 8}


@pytest.mark.slow
def test_a_running_shard_renews_its_heartbeat(worker_settings: Settings, s3_store: S3Store, redis_db: Redis) -> None:
    """A SimpleWorker has no monitor renewing heartbeats: the shard's progress callback does, so a killed
    worker's shard is abandoned after HEARTBEAT_TTL_S, not after the whole job timeout."""
    from dexfactory.jobs.queue import shard_task_id
    from rq.job import Job

    from services.sim_worker.context import worker_context
    from services.sim_worker.worker import HEARTBEAT_TTL_S, SimWorker

    record = make_record(num_trajectories=1, shard_size=1)
    save_job(s3_store, record)
    JobQueue(redis_db, worker_settings).submit(record)
    worker = SimWorker(["sim"], connection=redis_db)
    assert worker.get_heartbeat_ttl(Job.fetch(shard_task_id(record.job_id, 0), connection=redis_db)) == HEARTBEAT_TTL_S
    worker_context().heartbeat = worker.beat
    worker.work(burst=True)
    shard = Job.fetch(shard_task_id(record.job_id, 0), connection=redis_db)
    assert shard.started_at is not None and shard.last_heartbeat is not None
    assert (shard.last_heartbeat - shard.started_at).total_seconds() > 0.2  # renewed after the first rollout
    assert load_job(s3_store, record.job_id).state == JobState.succeeded
