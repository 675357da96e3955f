"""The sim worker's tasks on a real RQ worker (in-process, burst) and real Redis + S3: retries, the finalize
step's verdict, cancellation of a running shard, and progress that survives losing Redis."""

from typing import Any

import pytest
from dexfactory.datasets import layout
from dexfactory.datasets.spec import GenerationSpec
from dexfactory.jobs.progress import mark_cancelled, read_shard_states, summarize
from dexfactory.jobs.queue import JobQueue
from dexfactory.jobs.record import JobRecord, load_job, now, save_job
from dexfactory.runs import RunStatus, new_run_id
from dexfactory.settings import Settings
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from redis import Redis
from rq import SimpleWorker

from services.sim_worker.reporter import JobCancelledError, ShardReporter
from services.tasks import TASKS
from tests.services.conftest import auth, job_body


def make_record(tenant: str = "alpha", **spec: object) -> JobRecord:
    t = now()
    return JobRecord(
        job_id=new_run_id("job"), tenant=tenant, spec=GenerationSpec.model_validate(job_body(**spec)),
        request_hash="test", created_at=t, updated_at=t,
    )  # fmt: skip


def test_failing_shards_are_retried_then_the_job_fails_with_their_errors(
    worker_settings: Settings, s3_store: S3Store, redis_db: Redis
) -> None:
    # A policy that vanished after the job was accepted: every try of every shard fails, before simulating.
    record = make_record(policy="vanished-policy")
    save_job(s3_store, record)
    JobQueue(redis_db, worker_settings, TASKS).submit(record)
    SimpleWorker(["sim"], connection=redis_db).work(burst=True)
    states = read_shard_states(redis_db, record.job_id)
    assert [s.tries for s in states.values()] == [2, 2]  # 1 + shard_retries
    assert all(s.status == "failed" and "no policy 'vanished-policy'" in (s.error or "") for s in states.values())
    final = load_job(s3_store, record.job_id)
    assert final.state == RunStatus.failed and final.progress is not None and final.progress.shards_failed == 2
    assert len(final.errors) == 2 and final.errors[0].startswith("shard 0 (try 2): PolicyNotFoundError")


def test_a_cancelled_job_runs_no_shard(worker_settings: Settings, s3_store: S3Store, redis_db: Redis) -> None:
    record = make_record()
    save_job(s3_store, record)
    queue = JobQueue(redis_db, worker_settings, TASKS)
    queue.submit(record)
    mark_cancelled(redis_db, record.job_id, 60)  # as if cancelled between dequeue and start
    from services.sim_worker.tasks import finalize_task, run_shard_task

    assert run_shard_task(record.job_id, 0) == {"shard_index": 0, "skipped": "job cancelled"}
    assert not s3_store.exists(layout.shard_record_key(record.job_id, 0))
    save_job(s3_store, record.with_state(RunStatus.cancelled))
    assert finalize_task(record.job_id)["state"] == "cancelled"
    assert load_job(s3_store, record.job_id).state == RunStatus.cancelled


def test_the_reporter_stops_a_running_shard_once_cancelled(redis_db: Redis) -> None:
    from dexfactory.generation.shard import ShardProgress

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


def test_a_job_that_outlives_the_heartbeat_ttl_is_not_abandoned(
    worker_settings: Settings, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A SimpleWorker has no monitor renewing heartbeats: the sim worker's heartbeat thread does, for every
    job (a long finalize, a shard's encode, PPO training on `rl`), so only a dead worker's job is abandoned."""
    from rq import Queue

    import services.worker as worker

    monkeypatch.setattr(worker, "HEARTBEAT_TTL_S", 2)  # seconds; the real one is 10
    monkeypatch.setattr(worker, "HEARTBEAT_INTERVAL_S", 0.3)
    queue = Queue("rl", connection=redis_db)
    job = queue.enqueue("tests.services.rq_tasks.outlive_the_heartbeat_ttl", 3.5, job_timeout=60)
    worker.FactoryWorker([queue], connection=redis_db).work(burst=True)
    job.refresh()
    assert job.get_status() == "finished", job.latest_result()
    assert job.return_value() == {"still_started": True}
    assert job.started_at is not None and job.last_heartbeat is not None
    assert (job.last_heartbeat - job.started_at).total_seconds() > 2.5


def test_an_unexpected_finalize_error_fails_the_record_on_the_last_try(
    worker_settings: Settings, s3_store: S3Store, redis_db: Redis
) -> None:
    """Not only a FinalizeError ends the record: any error of the finalize step does, once it has used up
    its retry (the first try leaves the record queued for the retry), and RQ still records the error."""
    from dexfactory.jobs.queue import finalize_task_id
    from rq.job import Job

    record = make_record(num_trajectories=1, shard_size=1)
    save_job(s3_store, record)
    s3_store.put_json(layout.shard_record_key(record.job_id, 0), {"target": 1, "episodes": []})  # corrupt
    JobQueue(redis_db, worker_settings, TASKS).submit(record, skip_shards=frozenset({0}))
    worker = SimpleWorker(["sim"], connection=redis_db)
    worker.work(burst=True, max_jobs=1)
    assert load_job(s3_store, record.job_id).state == RunStatus.queued  # its retry is coming
    worker.work(burst=True)
    final = load_job(s3_store, record.job_id)
    assert final.state == RunStatus.failed and final.progress is not None
    assert final.errors and final.errors[0].startswith("finalize failed: KeyError")
    assert Job.fetch(finalize_task_id(record.job_id), connection=redis_db).get_status() == "failed"


def test_cancel_and_finalize_are_ordered_by_the_transition_lock(
    worker_settings: Settings, client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    """A cancel that arrives while the finalize step claims the job waits for the claim, then is refused
    (the dataset is being written); a claim that comes after a cancel fails, and finalize writes nothing."""
    import threading

    from services.sim_worker.context import worker_context
    from services.sim_worker.tasks import finalize_task

    jobs = worker_context().jobs
    job = client.post("/jobs", json=job_body(dataset={"id": "late"}), headers=auth()).json()
    record = load_job(s3_store, job["job_id"])
    claiming, go_on = threading.Event(), threading.Event()
    put_json = jobs.store.put_json

    def slow_claim(key: str, value: object) -> None:  # the claim holds the lock while it writes its marker
        if key == layout.finalizing_key(record.job_id):
            claiming.set()
            assert go_on.wait(30)
        put_json(key, value)

    jobs.store.put_json = slow_claim  # type: ignore[method-assign]
    claims: list[bool] = []
    claim = threading.Thread(target=lambda: claims.append(jobs.claim_finalize(record)))
    claim.start()
    assert claiming.wait(30)
    answers: list[Any] = []
    cancel = threading.Thread(
        target=lambda: answers.append(client.post(f"/jobs/{job['job_id']}/cancel", headers=auth()))
    )
    cancel.start()
    cancel.join(timeout=1.0)
    assert cancel.is_alive()  # the cancel waits for the claim's lock
    go_on.set()
    claim.join(timeout=30)
    cancel.join(timeout=30)
    jobs.store.put_json = put_json  # type: ignore[method-assign]
    (refused,) = answers
    assert claims == [True] and refused.status_code == 409 and "being finalized" in refused.json()["detail"]
    assert load_job(s3_store, job["job_id"]).state == RunStatus.queued

    other = client.post("/jobs", json=job_body(dataset={"id": "early"}), headers=auth()).json()
    stale = load_job(s3_store, other["job_id"])  # what a finalize step read before the cancel
    assert client.post(f"/jobs/{other['job_id']}/cancel", headers=auth()).status_code == 200
    assert jobs.claim_finalize(stale) is False
    assert finalize_task(other["job_id"])["state"] == "cancelled"
    assert load_job(s3_store, other["job_id"]).state == RunStatus.cancelled
    assert not s3_store.exists(layout.dataset_prefix(layout.tenant_dataset_id("alpha", "early")) + "manifest.json")


def test_evicted_renderers_are_closed() -> None:
    from dexfactory.lru import LRUCache

    class Closeable:
        closed = False

        def close(self) -> None:
            self.closed = True

    items = [Closeable() for _ in range(3)]
    cache = LRUCache[int, Closeable](2, on_evict=Closeable.close)
    for i, item in enumerate(items):
        cache.put(i, item)
    assert [item.closed for item in items] == [True, False, False]
    assert cache.get(0) is None and cache.get(1) is items[1]
    cache.put(3, Closeable())  # 1 was used last, so 2 goes
    assert items[2].closed and not items[1].closed


@pytest.mark.slow
def test_rejected_episodes_are_kept_even_when_none_was_accepted(
    worker_settings: Settings, client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    """keep_rejected: the rejected dataset is written first (so also when the job fails for want of accepted
    episodes) and gets the tenant's marker, so GET /datasets lists it."""
    body = job_body(
        num_trajectories=1, shard_size=1, max_attempts_per_trajectory=1, keep_rejected=True,
        success={"max_slip_m": 1e-6},  # no grasp holds this still: every episode is rejected
    )  # fmt: skip
    job = client.post("/jobs", json=body, headers=auth()).json()
    SimpleWorker(["sim"], connection=redis_db).work(burst=True)
    final = load_job(s3_store, job["job_id"])
    assert final.state == RunStatus.failed and "no accepted episodes" in final.errors[0]
    assert "the rejected episodes are in dataset 'grasps-rejected'" in final.errors[0]
    listed = client.get("/datasets", headers=auth()).json()["items"]
    assert [(d["dataset_id"], d["episodes"]) for d in listed] == [("grasps-rejected", 1)]
    assert client.get("/datasets/grasps-rejected", headers=auth()).json()["counts"]["episodes"] == 1
    assert client.get("/datasets/grasps", headers=auth()).status_code == 404


def test_warm_up_loads_the_default_jobs_policy_before_the_first_task(worker_settings: Settings) -> None:
    from dexfactory.rl.policy_record import REFERENCE, default_policy_for

    from services.sim_worker.context import worker_context

    ctx = worker_context()
    ctx.warm_up()
    spec = GenerationSpec()
    policy_id = default_policy_for(spec.scene.hand, spec.timing)
    assert len(ctx._policies) == (0 if policy_id == REFERENCE else 1) and len(ctx._sims) == 1
    assert ctx.policy(policy_id) is ctx.policy(policy_id)  # the first task finds it loaded


def test_a_finalize_error_names_the_tenants_own_dataset_id(
    worker_settings: Settings, s3_store: S3Store, redis_db: Redis
) -> None:
    """Finalize works on the store's ids ('alpha/same'); the job's error is read by the tenant, who named 'same'."""
    from services.sim_worker.tasks import finalize_task

    record = make_record(num_trajectories=1, shard_size=1, dataset={"id": "same"})
    save_job(s3_store, record)
    s3_store.put_json(layout.shard_record_key(record.job_id, 0), {"target": 1, "episodes": []})
    manifest = layout.dataset_prefix(layout.tenant_dataset_id("alpha", "same")) + layout.MANIFEST_PATH
    s3_store.put_json(manifest, {"jobs": [{"job_id": "job-000000000000-00000000"}]})  # made by another job
    assert finalize_task(record.job_id)["state"] == "failed"
    final = load_job(s3_store, record.job_id)
    assert final.errors == ["dataset 'same' already exists; set dataset.append=true to add to it"]
