"""Jobs through the API against real Redis and S3, with no worker running: what POST, GET, list, cancel
and Idempotency-Key do to the record in the store and the entries on the queue."""

import threading
import time
from typing import Any

import pytest
from dexfactory.datasets import layout
from dexfactory.jobs.queue import FINALIZE_TASK, SHARD_TASK, TRAIN_TASK, finalize_task_id, shard_task_id
from dexfactory.jobs.record import JOBS
from dexfactory.rl.policy_record import PolicyRecord, default_policy_for
from dexfactory.rl.spec import TrainingSpec
from dexfactory.skill.timing import SkillTiming
from dexfactory.skill.version import REFERENCE_SKILL_VERSION
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from pydantic import SecretStr
from redis import Redis
from rq import Queue
from rq.job import Job, JobStatus

from services.tasks import TASKS
from tests.services.conftest import auth, job_body


def create(client: TestClient, tenant: str = "alpha", headers: dict[str, str] | None = None, **body: Any) -> Any:
    response = client.post("/jobs", json=job_body(**body), headers={**auth(tenant), **(headers or {})})
    assert response.status_code == 202, response.text
    assert response.headers["Location"] == f"/jobs/{response.json()['job_id']}"
    return response.json()


def trained_policy(
    s3_store: S3Store,
    policy_id: str,
    tenant: str = "alpha",
    status: str = "succeeded",
    reference_skill_version: int = REFERENCE_SKILL_VERSION,
) -> None:
    """A policy record as the rl trainer leaves it (the checkpoint file itself is not needed to submit)."""
    checkpoint = {"key": f"policies/{policy_id}/checkpoints/1.zip", "sha256": "0" * 64}
    record = PolicyRecord.model_validate(
        {"policy_id": policy_id, "tenant": tenant, "status": status, "spec": TrainingSpec(), "checkpoint": checkpoint,
         "reference_skill_version": reference_skill_version}
    )  # fmt: skip
    s3_store.put_json(f"policies/{policy_id}/policy.json", record.model_dump(mode="json"))


def test_create_writes_the_record_and_queues_shards_then_finalize(
    client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    job = create(client, num_trajectories=10, shard_size=4)  # durable when POST answers: no waiting
    assert job["state"] == "queued" and job["dataset_id"] == "grasps"
    assert job["spec"]["policy"] == default_policy_for("shadow_hand", SkillTiming())  # "auto", resolved
    assert job["progress"] == {**job["progress"], "shards_total": 3, "shards_done": 0, "target": 10, "accepted": 0}
    record = s3_store.get_json(JOBS.key(job["job_id"]))
    assert record["tenant"] == "alpha" and record["spec"]["num_trajectories"] == 10
    sim = Queue("sim", connection=redis_db)
    assert sim.job_ids == [shard_task_id(job["job_id"], i) for i in range(3)]
    shard = Job.fetch(sim.job_ids[0], connection=redis_db)
    assert shard.func_name == TASKS[SHARD_TASK] and shard.args == (job["job_id"], 0) and shard.retries_left == 1
    finalize = Job.fetch(finalize_task_id(job["job_id"]), connection=redis_db)
    assert finalize.func_name == TASKS[FINALIZE_TASK] and finalize.get_status() == JobStatus.DEFERRED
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
    assert s3_store.get_json(JOBS.key(job["job_id"]))["state"] == "cancelled"
    again = client.post(f"/jobs/{job['job_id']}/cancel", headers=auth())
    assert again.status_code == 409 and "already cancelled" in again.json()["detail"]


def test_idempotency_key_same_body_same_job(client: TestClient, redis_db: Redis) -> None:
    key = {"Idempotency-Key": "run-42"}
    first = client.post("/jobs", json=job_body(), headers={**auth(), **key})
    # Same meaning, different spelling: defaults written out still name the same job.
    replay = client.post("/jobs", json=job_body(seed=0, policy="auto"), headers={**auth(), **key})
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
    assert len(Queue("sim", connection=redis_db).job_ids) == 2


def test_existing_dataset_needs_append(client: TestClient, s3_store: S3Store) -> None:
    s3_store.put_json(layout.dataset_prefix(layout.tenant_dataset_id("alpha", "grasps")) + "manifest.json", {})
    response = client.post("/jobs", json=job_body(), headers=auth())
    assert response.status_code == 409 and "append" in response.json()["detail"]
    assert create(client, dataset={"id": "grasps", "append": True})["state"] == "queued"
    assert create(client, "beta")["state"] == "queued"  # beta's "grasps" is another dataset


def test_a_second_job_into_a_dataset_an_unfinished_job_makes_is_a_409(client: TestClient, redis_db: Redis) -> None:
    """It would run in full and then fail at finalize (the dataset exists by then): refused at once instead."""
    first = create(client, dataset={"id": "same"})
    second = client.post("/jobs", json=job_body(dataset={"id": "same"}), headers=auth())
    assert second.status_code == 409, second.text
    detail = second.json()["detail"]
    assert detail == (
        f"job {first['job_id']}, still queued or running, makes dataset 'same': once it has ended, add to the "
        "dataset with dataset.append=true, or pick another id"
    )
    appending = client.post("/jobs", json=job_body(dataset={"id": "same", "append": True}), headers=auth())
    assert appending.status_code == 409  # it would make the dataset first if it finalized first
    assert create(client, "beta", dataset={"id": "same"})["state"] == "queued"  # beta's "same" is another dataset
    # Jobs that all append share a dataset; a new one into it is refused while they run.
    grow = [create(client, dataset={"id": "grow", "append": True})["job_id"] for _ in range(2)]
    new = client.post("/jobs", json=job_body(dataset={"id": "grow"}), headers=auth())
    assert (
        new.status_code == 409
        and f"job {grow[0]}, still queued or running, appends to dataset 'grow'" in (new.json()["detail"])
    )
    # Once the first has ended, its dataset id is free again (here: no dataset was written, so no append needed).
    assert client.post(f"/jobs/{first['job_id']}/cancel", headers=auth()).status_code == 200
    assert create(client, dataset={"id": "same"})["state"] == "queued"
    # Concurrent POSTs into one new dataset id: exactly one is taken (the check runs under the tenant's lock).
    answers: list[int] = []
    threads = [
        threading.Thread(
            target=lambda: answers.append(
                client.post("/jobs", json=job_body(dataset={"id": "race"}), headers=auth()).status_code
            )
        )
        for _ in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(answers) == [202, 409, 409, 409]


def test_jobs_that_name_no_dataset_get_one_each(client: TestClient) -> None:
    body = job_body()
    del body["dataset"]
    first, second = (client.post("/jobs", json=body, headers=auth()).json() for _ in range(2))
    assert first["dataset_id"] != second["dataset_id"]
    assert first["dataset_id"] == "ds-" + first["job_id"].removeprefix("job-")


def test_past_the_pending_shard_limits_post_is_429_with_retry_after(
    client: TestClient, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    ctx = client.app.state.context  # type: ignore[attr-defined]
    limits = {"max_pending_shards_per_tenant": 3, "max_pending_shards": 5, "busy_retry_after_s": 7}
    monkeypatch.setattr(ctx.jobs, "settings", ctx.settings.model_copy(update=limits))
    first = create(client, num_trajectories=12, shard_size=4, dataset={"id": "a"})  # 3 shards: alpha is full
    busy = client.post("/jobs", json=job_body(dataset={"id": "b"}), headers=auth())
    assert busy.status_code == 429 and busy.headers["Retry-After"] == "7"
    assert "3 of your shards are still pending" in busy.json()["detail"]
    create(client, "beta", num_trajectories=8, dataset={"id": "c"})  # beta has room: 5 pending in all now
    everyone = client.post("/jobs", json=job_body(num_trajectories=4, dataset={"id": "d"}), headers=auth("beta"))
    assert everyone.status_code == 429 and "the factory's" in everyone.json()["detail"]
    # A job that ends frees its shards' places.
    client.post(f"/jobs/{first['job_id']}/cancel", headers=auth())
    assert create(client, num_trajectories=8, dataset={"id": "b"})["state"] == "queued"


def test_policies_are_queued_for_the_rl_worker(client: TestClient, s3_store: S3Store, redis_db: Redis) -> None:
    response = client.post("/policies", json={"total_timesteps": 2048}, headers=auth())
    assert response.status_code == 202
    policy = response.json()
    assert policy["status"] == "queued" and policy["spec"]["total_timesteps"] == 2048
    record = s3_store.get_json(f"policies/{policy['policy_id']}/policy.json")
    assert record["tenant"] == "alpha" and record["status"] == "queued"
    (train,) = Queue("rl", connection=redis_db).jobs
    assert train.func_name == TASKS[TRAIN_TASK] == "services.rl_trainer.worker.train_policy"
    assert train.args == (policy["policy_id"],)  # only the id travels: the spec is the record's
    assert client.get(f"/policies/{policy['policy_id']}", headers=auth()).json() == policy
    assert [p["policy_id"] for p in client.get("/policies", headers=auth()).json()["items"]] == [policy["policy_id"]]
    # A queued policy cannot generate yet.
    refused = client.post("/jobs", json=job_body(policy=policy["policy_id"]), headers=auth())
    assert refused.status_code == 422 and "queued" in refused.json()["detail"][0]["msg"]


def test_health_readiness_and_metrics(settings: Any) -> None:
    from services.api.main import create_app

    client = TestClient(create_app(settings.model_copy(update={"metrics_token": SecretStr("m-token")})))
    metrics = {"Authorization": "Bearer m-token"}
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json() == {"status": "ready", "checks": {"redis": "ok", "store": "ok"}}
    job = create(client)
    text = client.get("/metrics", headers=metrics).text
    assert 'dexfactory_http_requests_total{method="POST",route="/jobs",status="202"} 1.0' in text
    assert "dexfactory_jobs_created_total 1.0" in text
    assert 'dexfactory_queue_depth{queue="sim"} 2.0' in text
    client.post(f"/jobs/{job['job_id']}/cancel", headers=auth())
    assert "dexfactory_jobs_cancelled_total 1.0" in client.get("/metrics", headers=metrics).text


def test_readiness_reports_a_dead_redis(settings: Any, s3_store: S3Store) -> None:
    from services.api.main import create_app

    dead = settings.model_copy(update={"redis_url": "redis://127.0.0.1:1/0"})
    with TestClient(create_app(dead)) as client:
        response = client.get("/readyz")
        assert response.status_code == 503
        assert response.json()["checks"] == {"redis": "unavailable", "store": "ok"}  # no host, no exception
        unavailable = client.post("/jobs", json=job_body(), headers=auth())
        assert (
            unavailable.status_code == 503 and unavailable.json()["detail"] == "queue (Redis) unavailable; retry later"
        )


def test_readiness_reports_an_unreachable_store_at_once(settings: Any, s3_endpoint: str) -> None:
    """No S3 retries for readiness: a probe answers now, not after the 45 s an upload would keep trying."""
    from services.api.main import create_app
    from services.local_stack import TcpProxy

    proxy = TcpProxy(int(s3_endpoint.rsplit(":", 1)[1]))
    try:
        with TestClient(create_app(settings.model_copy(update={"s3_endpoint": f"127.0.0.1:{proxy.port}"}))) as client:
            assert client.get("/readyz").status_code == 200
            proxy.down()
            started = time.monotonic()
            response = client.get("/readyz")
            assert time.monotonic() - started < 5
            assert response.status_code == 503 and response.json()["checks"] == {"redis": "ok", "store": "unavailable"}
            proxy.up()
            assert client.get("/readyz").status_code == 200
    finally:
        proxy.close()


def test_a_failed_post_leaves_its_idempotency_key_free_and_no_queue_entries(
    client: TestClient, s3_store: S3Store, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The store fails while the job is written: the client gets a 503, nothing is queued, and a retry with
    the same key makes the job."""
    from dexfactory.storage.base import StorageError

    ctx = client.app.state.context  # type: ignore[attr-defined]
    put_json = ctx.store.put_json

    def store_down(key: str, value: object) -> None:
        if key.startswith(layout.JOBS):
            raise StorageError("connection refused")
        put_json(key, value)

    monkeypatch.setattr(ctx.store, "put_json", store_down)
    key = {"Idempotency-Key": "k-retry"}
    failed = client.post("/jobs", json=job_body(), headers={**auth(), **key})
    assert failed.status_code == 503 and Queue("sim", connection=redis_db).job_ids == []
    monkeypatch.setattr(ctx.store, "put_json", put_json)
    job = create(client, headers=key)
    assert Queue("sim", connection=redis_db).job_ids == [shard_task_id(job["job_id"], i) for i in range(2)]


def test_an_idempotency_key_survives_losing_redis(client: TestClient, redis_db: Redis) -> None:
    key = {"Idempotency-Key": "k-durable"}
    first = create(client, headers=key)
    redis_db.flushdb()
    replay = client.post("/jobs", json=job_body(), headers={**auth(), **key})
    assert replay.status_code == 202 and replay.json()["job_id"] == first["job_id"]
    assert replay.headers["Idempotent-Replayed"] == "true"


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
    trained_policy(s3_store, "pol-trained")
    assert create(client, policy="pol-trained")["spec"]["policy"] == "pol-trained"
    theirs = client.post("/jobs", json=job_body(policy="pol-trained"), headers=auth("beta"))
    assert theirs.status_code == 422 and "no policy 'pol-trained'" in theirs.json()["detail"][0]["msg"]
    missing = client.post("/jobs", json=job_body(policy="pol-missing"), headers=auth())
    assert missing.status_code == 422 and "no policy 'pol-missing'" in missing.json()["detail"][0]["msg"]
    trained_policy(s3_store, "pol-late", status="running")
    running = client.post("/jobs", json=job_body(policy="pol-late"), headers=auth())
    assert running.status_code == 422 and "'running'" in running.json()["detail"][0]["msg"]
    lite = client.post("/jobs", json=job_body(policy="pol-trained", scene={"hand": "shadow_lite"}), headers=auth())
    assert lite.status_code == 422 and "trained for the shadow_hand" in lite.json()["detail"][0]["msg"]


def test_a_policy_trained_over_another_reference_skill_is_refused(client: TestClient, s3_store: S3Store) -> None:
    """A residual corrects the reference trajectory it was trained over; over another one it is not a policy."""
    trained_policy(s3_store, "pol-old", reference_skill_version=REFERENCE_SKILL_VERSION - 1)
    old = client.post("/jobs", json=job_body(policy="pol-old"), headers=auth())
    assert old.status_code == 422
    message = old.json()["detail"][0]["msg"]
    assert f"version {REFERENCE_SKILL_VERSION - 1} of the reference skill" in message and "train it again" in message


def test_each_hand_gets_its_shipped_residual_and_not_the_others(client: TestClient) -> None:
    """The Lite's shipped checkpoint serves a Lite job that asks for auto; a five-finger job cannot name it."""
    lite = {"hand": "shadow_lite"}
    assert create(client, scene=lite, dataset={"id": "lite"})["spec"]["policy"] == "default-lite"
    assert (
        create(client, policy="default-lite", scene=lite, dataset={"id": "lite2"})["spec"]["policy"] == "default-lite"
    )
    assert create(client)["spec"]["policy"] == "default"
    five = client.post("/jobs", json=job_body(policy="default-lite"), headers=auth())
    assert five.status_code == 422 and "trained for the shadow_lite" in five.json()["detail"][0]["msg"]
    lite = client.post("/jobs", json=job_body(policy="default", scene={"hand": "shadow_lite"}), headers=auth())
    assert lite.status_code == 422 and "trained for the shadow_hand" in lite.json()["detail"][0]["msg"]


def test_polling_a_job_shows_its_end(client: TestClient, s3_store: S3Store) -> None:
    from dexfactory.jobs.record import JobRecord, save_job
    from dexfactory.runs import RunStatus

    job = create(client)
    for _ in range(2):
        assert client.get(f"/jobs/{job['job_id']}", headers=auth()).json()["state"] == "queued"
    record = JobRecord.model_validate(s3_store.get_json(JOBS.key(job["job_id"])))
    save_job(s3_store, record.with_state(RunStatus.failed, errors=["shards [0] did not finish"]))
    ended = client.get(f"/jobs/{job['job_id']}", headers=auth()).json()
    assert ended["state"] == "failed" and ended["errors"] == ["shards [0] did not finish"]
