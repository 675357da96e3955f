"""Jobs through the API against real Redis and S3, with no worker running: what POST, GET, list, cancel
and Idempotency-Key do to the record in the store and the entries on the queue."""

import threading
from typing import Any

import pytest
from dexfactory.datasets import layout
from dexfactory.jobs.admission import EPOCH, datasets_key
from dexfactory.jobs.queue import FINALIZE_TASK, SHARD_TASK, finalize_task_id, shard_task_id
from dexfactory.rl.checkpoints import default_policy_id
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from redis import Redis
from redis.exceptions import ConnectionError as RedisConnectionError
from rq import Queue
from rq.job import Job, JobStatus

from services.api.api.routes.jobs import _idempotency_slot
from tests.services.conftest import admitted, auth, job_body


def create(client: TestClient, tenant: str = "alpha", headers: dict[str, str] | None = None, **body: Any) -> Any:
    response = client.post("/jobs", json=job_body(**body), headers={**auth(tenant), **(headers or {})})
    assert response.status_code == 202, response.text
    return admitted(client, response.json())


def test_create_writes_the_record_and_queues_shards_then_finalize(
    client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    job = create(client, num_trajectories=10, shard_size=4)
    assert job["state"] == "queued" and job["dataset_id"] == "grasps"
    assert job["progress"] == {**job["progress"], "shards_total": 3, "shards_done": 0, "target": 10, "accepted": 0}
    record = s3_store.get_json(layout.job_record_key(job["job_id"]))
    assert record["tenant"] == "alpha" and record["spec"]["num_trajectories"] == 10
    sim = Queue("sim", connection=redis_db)
    assert sim.job_ids == [shard_task_id(job["job_id"], i) for i in range(3)]
    shard = Job.fetch(sim.job_ids[0], connection=redis_db)
    assert shard.func_name == SHARD_TASK and shard.args == (job["job_id"], 0) and shard.retries_left == 1
    finalize = Job.fetch(finalize_task_id(job["job_id"]), connection=redis_db)
    assert finalize.func_name == FINALIZE_TASK and finalize.get_status() == JobStatus.DEFERRED
    assert set(finalize.dependency_ids) == set(sim.job_ids)


def test_get_and_list_with_pagination_and_state_filter(client: TestClient) -> None:
    ids = [create(client, dataset={"id": f"d{i}"})["job_id"] for i in range(3)]
    assert client.get(f"/jobs/{ids[0]}", headers=auth()).json()["job_id"] == ids[0]
    first = client.get("/jobs?limit=2", headers=auth()).json()
    assert [j["job_id"] for j in first["items"]] == ids[:0:-1]  # newest first
    second = client.get(f"/jobs?limit=2&cursor={first['next_cursor']}", headers=auth()).json()
    assert [j["job_id"] for j in second["items"]] == ids[:1] and second["next_cursor"] is None
    client.post(f"/jobs/{ids[1]}/cancel", headers=auth())
    cancelled = client.get("/jobs?state=cancelled", headers=auth()).json()["items"]
    queued = client.get("/jobs?state=queued", headers=auth()).json()["items"]
    assert [j["job_id"] for j in cancelled] == [ids[1]]
    assert [j["job_id"] for j in queued] == [ids[2], ids[0]]


def test_cancel_removes_the_pending_shards(client: TestClient, s3_store: S3Store, redis_db: Redis) -> None:
    other = create(client, dataset={"id": "other"})
    job = create(client, num_trajectories=12, shard_size=4)
    response = client.post(f"/jobs/{job['job_id']}/cancel", headers=auth())
    assert response.status_code == 200 and response.json()["state"] == "cancelled"
    sim = Queue("sim", connection=redis_db)
    assert all(not i.startswith(job["job_id"]) for i in sim.job_ids)  # its shards are gone...
    assert [i for i in sim.job_ids if i.startswith(other["job_id"])]  # ...another job's are not
    finalize = Job.fetch(finalize_task_id(job["job_id"]), connection=redis_db)
    assert finalize.get_status() == JobStatus.CANCELED
    assert s3_store.get_json(layout.job_record_key(job["job_id"]))["state"] == "cancelled"
    again = client.post(f"/jobs/{job['job_id']}/cancel", headers=auth())
    assert again.status_code == 409 and "already cancelled" in again.json()["detail"]


def test_idempotency_key_same_body_same_job(client: TestClient, redis_db: Redis) -> None:
    key = {"Idempotency-Key": "run-42"}
    first = client.post("/jobs", json=job_body(), headers={**auth(), **key})
    admitted(client, first.json())
    # Same meaning, different spelling: defaults written out still name the same job.
    replay = client.post("/jobs", json=job_body(seed=0, policy=default_policy_id()), headers={**auth(), **key})
    assert replay.status_code == 202 and replay.json()["job_id"] == first.json()["job_id"]
    assert replay.headers["Idempotent-Replayed"] == "true" and "Idempotent-Replayed" not in first.headers
    assert len(Queue("sim", connection=redis_db).job_ids) == 2  # queued once
    # The same key is another tenant's own key.
    assert create(client, "beta", headers=key)["job_id"] != first.json()["job_id"]


def test_idempotency_key_different_body_is_refused(client: TestClient) -> None:
    key = {"Idempotency-Key": "run-43"}
    first = create(client, headers=key)
    response = client.post("/jobs", json=job_body(seed=7), headers={**auth(), **key})
    assert response.status_code == 422
    (error,) = response.json()["detail"]
    assert error["loc"] == ["header", "Idempotency-Key"]
    assert "different request body" in error["msg"] and first["job_id"] in error["msg"]


def test_concurrent_requests_with_one_key_make_one_job(client: TestClient, redis_db: Redis) -> None:
    results: list[str] = []

    def post() -> None:
        response = client.post("/jobs", json=job_body(), headers={**auth(), "Idempotency-Key": "burst"})
        results.append(response.json()["job_id"])

    threads = [threading.Thread(target=post) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 8 and len(set(results)) == 1
    admitted(client, {"job_id": results[0]})
    assert len(Queue("sim", connection=redis_db).job_ids) == 2


def test_existing_dataset_needs_append(client: TestClient, s3_store: S3Store, redis_db: Redis) -> None:
    """Known from the Redis dataset index (which the finalize step adds to), or from the store while the index
    is rebuilt after a Redis loss."""
    ctx = client.app.state.context  # type: ignore[attr-defined]
    ctx.admitter.stop()
    manifest = layout.dataset_prefix(layout.tenant_dataset_id("alpha", "grasps")) + "manifest.json"
    s3_store.put_json(manifest, {})
    s3_store.put_json(layout.tenant_marker_key("alpha", "datasets", "grasps"), {"dataset_id": "grasps"})
    redis_db.delete(EPOCH)  # Redis lost, the index not rebuilt yet: the store answers
    response = client.post("/jobs", json=job_body(), headers=auth())
    assert response.status_code == 409 and "append" in response.json()["detail"]
    ctx.admitter.reconcile()
    assert redis_db.sismember(datasets_key("alpha"), "grasps") and redis_db.exists(EPOCH)
    s3_store.delete(manifest)  # from now on the index answers, without asking the store
    response = client.post("/jobs", json=job_body(), headers=auth())
    assert response.status_code == 409 and "append" in response.json()["detail"]
    ctx.admitter.start()
    assert create(client, dataset={"id": "grasps", "append": True})["state"] == "queued"
    assert create(client, "beta")["state"] == "queued"  # beta's "grasps" is another dataset


def test_policies_are_queued_for_the_rl_worker(client: TestClient, s3_store: S3Store, redis_db: Redis) -> None:
    response = client.post("/policies", json={"total_timesteps": 2048}, headers=auth())
    assert response.status_code == 202
    policy = response.json()
    assert policy["status"] == "queued" and policy["spec"]["total_timesteps"] == 2048
    record = s3_store.get_json(f"policies/{policy['policy_id']}/policy.json")
    assert record["tenant"] == "alpha" and record["status"] == "queued"
    (train,) = Queue("rl", connection=redis_db).jobs
    assert train.func_name == "services.rl_trainer.worker.train_policy"
    assert train.args == (policy["policy_id"], record["spec"])
    assert client.get(f"/policies/{policy['policy_id']}", headers=auth()).json() == policy
    assert [p["policy_id"] for p in client.get("/policies", headers=auth()).json()["items"]] == [policy["policy_id"]]
    # A queued policy cannot generate yet.
    refused = client.post("/jobs", json=job_body(policy=policy["policy_id"]), headers=auth())
    assert refused.status_code == 422 and "queued" in refused.json()["detail"][0]["msg"]


def test_health_readiness_and_metrics(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json() == {"status": "ready", "checks": {"redis": "ok", "store": "ok"}}
    create(client)
    text = client.get("/metrics").text
    assert 'dexfactory_http_requests_total{method="POST",route="/jobs",status="202"} 1.0' in text
    assert 'dexfactory_queue_depth{queue="sim"} 2.0' in text


def test_readiness_reports_a_dead_redis(settings: Any, s3_store: S3Store) -> None:
    from services.api.main import create_app

    dead = settings.model_copy(update={"redis_url": "redis://127.0.0.1:1/0"})
    with TestClient(create_app(dead)) as client:
        response = client.get("/readyz")
        assert response.status_code == 503
        assert response.json()["checks"]["store"] == "ok" and "Connection" in response.json()["checks"]["redis"]
        unavailable = client.post("/jobs", json=job_body(), headers=auth())
        assert unavailable.status_code == 503 and "Redis" in unavailable.json()["detail"]


def test_a_job_whose_queueing_fails_is_queued_on_the_next_try(
    client: TestClient, s3_store: S3Store, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Redis fails after the shards were queued but before the finalize job was: the client already has its
    202; the admitter tries again and adds only what is missing (each shard is queued once)."""
    ctx = client.app.state.context  # type: ignore[attr-defined]
    enqueue_call = ctx.queue.sim.enqueue_call
    calls: list[int] = []

    def lost_once(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        if len(calls) == 1:
            raise RedisConnectionError("Connection reset by peer")
        return enqueue_call(*args, **kwargs)

    monkeypatch.setattr(ctx.queue.sim, "enqueue_call", lost_once)
    job = create(client, headers={"Idempotency-Key": "k-lost"})
    assert len(calls) == 2
    assert Queue("sim", connection=redis_db).job_ids == [shard_task_id(job["job_id"], i) for i in range(2)]
    assert Job.fetch(finalize_task_id(job["job_id"]), connection=redis_db).get_status() == JobStatus.DEFERRED
    assert s3_store.get_json(layout.job_record_key(job["job_id"]))["state"] == "queued"


def test_a_staged_job_is_visible_and_can_be_cancelled_before_admission(
    client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    ctx = client.app.state.context  # type: ignore[attr-defined]
    ctx.admitter.stop()
    key = {"Idempotency-Key": "k-staged"}
    job = client.post("/jobs", json=job_body(), headers={**auth(), **key}).json()
    assert redis_db.ttl(_idempotency_slot("alpha", "k-staged")) > ctx.settings.idempotency_ttl_s - 60
    assert client.get(f"/jobs/{job['job_id']}", headers=auth()).json()["state"] == "queued"
    assert not s3_store.exists(layout.job_record_key(job["job_id"]))  # not durable yet
    cancelled = client.post(f"/jobs/{job['job_id']}/cancel", headers=auth()).json()
    assert cancelled["state"] == "cancelled"
    assert s3_store.get_json(layout.job_record_key(job["job_id"]))["state"] == "cancelled"
    assert ctx.admitter.admit_next() == job["job_id"]  # taken off the staged list, and nothing queued
    assert Queue("sim", connection=redis_db).job_ids == []
    assert [j["job_id"] for j in client.get("/jobs", headers=auth()).json()["items"]] == [job["job_id"]]
    replay = client.post("/jobs", json=job_body(), headers={**auth(), **key})
    assert replay.json()["job_id"] == job["job_id"] and replay.json()["state"] == "cancelled"
    ctx.admitter.start()


def test_reserved_and_too_long_dataset_ids_are_refused(client: TestClient) -> None:
    reserved = client.post("/jobs", json=job_body(dataset={"id": "grasps-rejected"}), headers=auth())
    assert reserved.status_code == 422
    (error,) = reserved.json()["detail"]
    assert error["loc"] == ["body", "dataset", "id"] and "reserved" in error["msg"]
    long_id = "d" * 55  # + "-rejected" is 64 characters, one too many
    too_long = client.post("/jobs", json=job_body(keep_rejected=True, dataset={"id": long_id}), headers=auth())
    assert too_long.status_code == 422 and "at most 54 characters" in too_long.json()["detail"][0]["msg"]
    assert create(client, keep_rejected=True, dataset={"id": long_id[:54]})["state"] == "queued"
    assert create(client, dataset={"id": long_id})["state"] == "queued"  # no rejected dataset to name


def test_a_trained_policy_is_checked_by_its_record_alone(client: TestClient, s3_store: S3Store) -> None:
    """POST /jobs reads the policy's record; it does not download the checkpoint (the workers do)."""
    record = {"status": "succeeded", "tenant": "alpha", "checkpoint": {"key": "policies/pol-x/none.zip", "sha256": "0"}}
    s3_store.put_json("policies/pol-trained/policy.json", record)
    assert create(client, policy="pol-trained")["spec"]["policy"] == "pol-trained"
    theirs = client.post("/jobs", json=job_body(policy="pol-trained"), headers=auth("beta"))
    assert theirs.status_code == 422 and "no policy 'pol-trained'" in theirs.json()["detail"][0]["msg"]
    missing = client.post("/jobs", json=job_body(policy="pol-missing"), headers=auth())
    assert missing.status_code == 422 and "no policy 'pol-missing'" in missing.json()["detail"][0]["msg"]


def test_policy_records_are_cached_until_trained(
    client: TestClient, s3_store: S3Store, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A record still training is looked up again after POLICY_RECORD_TTL_S; a trained one is kept."""
    import services.api.context

    key = "policies/pol-late/policy.json"
    s3_store.put_json(key, {"status": "running", "tenant": "alpha"})
    running = client.post("/jobs", json=job_body(policy="pol-late"), headers=auth())
    assert running.status_code == 422 and "'running'" in running.json()["detail"][0]["msg"]
    s3_store.put_json(key, {"status": "succeeded", "tenant": "alpha", "checkpoint": {"key": "k", "sha256": "0"}})
    cached = client.post("/jobs", json=job_body(policy="pol-late"), headers=auth())
    assert cached.status_code == 422  # within the TTL: the cached answer
    monkeypatch.setattr(services.api.context, "POLICY_RECORD_TTL_S", 0.0)
    assert create(client, policy="pol-late")["spec"]["policy"] == "pol-late"
    s3_store.delete(key)  # trained: no longer read from the store
    assert create(client, policy="pol-late", dataset={"id": "again"})["spec"]["policy"] == "pol-late"


def test_polling_a_job_reads_its_record_from_the_store_once_until_it_ends(
    client: TestClient, s3_store: S3Store, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dexfactory.jobs.progress import mark_ended
    from dexfactory.jobs.record import JobRecord, JobState, save_job

    ctx = client.app.state.context  # type: ignore[attr-defined]
    job = create(client)
    reads: list[str] = []
    get_json = ctx.store.get_json
    monkeypatch.setattr(ctx.store, "get_json", lambda key: reads.append(key) or get_json(key))
    for _ in range(3):
        assert client.get(f"/jobs/{job['job_id']}", headers=auth()).json()["state"] == "queued"
    # (Only the job's own record counts: the app's reconciler may read its checkpoint meanwhile.)
    assert [key for key in reads if key.startswith(layout.JOBS)] == [layout.job_record_key(job["job_id"])]
    # The job ends (as the finalize step ends it): the next poll reads the final record.
    record = JobRecord.model_validate(get_json(layout.job_record_key(job["job_id"])))
    save_job(s3_store, record.with_state(JobState.failed, errors=["shards [0] did not finish"]))
    mark_ended(redis_db, job["job_id"], 60)
    ended = client.get(f"/jobs/{job['job_id']}", headers=auth()).json()
    assert ended["state"] == "failed" and ended["errors"] == ["shards [0] did not finish"]
