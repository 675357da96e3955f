"""BC runs through the API against real Redis and S3, with no trainer running: what POST, GET, list, cancel,
the per-tenant limit and Idempotency-Key do to the record in the store and the entry on the ``bc`` queue."""

import threading
from collections.abc import Iterator
from typing import Any

import pytest
from dexfactory.bc.record import BCRunRecord, bc_run_key
from dexfactory.bc.spec import BCRunSpec
from dexfactory.datasets import layout
from dexfactory.jobs.queue import BC_QUEUE, BC_TASK, bc_task_id
from dexfactory.jobs.redis_keys import bc_cancel_key
from dexfactory.settings import Settings
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from redis import Redis
from rq import Queue
from rq.job import Job, JobStatus

from services.tasks import TASKS
from tests.services.conftest import auth


def dataset(s3_store: S3Store, dataset_id: str, tenant: str = "alpha") -> None:
    """A dataset as far as POST /bc-runs looks: its manifest under the tenant's namespace."""
    s3_store.put_json(layout.dataset_prefix(layout.tenant_dataset_id(tenant, dataset_id)) + "manifest.json", {})


def body(*datasets: str, **overrides: Any) -> dict[str, Any]:
    return {"datasets": [{"id": d} for d in datasets or ("grasps",)], **overrides}


def create(client: TestClient, tenant: str = "alpha", headers: dict[str, str] | None = None, **kw: Any) -> Any:
    response = client.post("/bc-runs", json=body(**kw), headers={**auth(tenant), **(headers or {})})
    assert response.status_code == 202, response.text
    assert response.headers["Location"] == f"/bc-runs/{response.json()['run_id']}"
    return response.json()


def stored(s3_store: S3Store, run_id: str) -> BCRunRecord:
    return BCRunRecord.model_validate(s3_store.get_json(bc_run_key(run_id)))


def finished_run(s3_store: S3Store, run_id: str, tenant: str = "alpha", status: str = "succeeded", **spec: Any) -> None:
    """A run's record as the trainer leaves it (the checkpoint file itself is not needed to continue it)."""
    checkpoint = {"key": f"bc-runs/{run_id}/policy.pt", "sha256": "0" * 64, "size": 1}
    record = BCRunRecord.model_validate(
        {"run_id": run_id, "tenant": tenant, "status": status, "spec": BCRunSpec.model_validate(body(**spec)),
         "created_at": "2026-01-01T00:00:00Z", "checkpoint": checkpoint}
    )  # fmt: skip
    s3_store.put_json(bc_run_key(run_id), record.model_dump(mode="json"))
    s3_store.put_json(layout.tenant_marker_key(tenant, "bc-runs", run_id), {"run_id": run_id})


@pytest.fixture
def roomy(settings: Settings) -> Iterator[TestClient]:
    """A client whose tenants may have 10 BC runs queued at once."""
    from services.api.main import create_app

    with TestClient(create_app(settings.model_copy(update={"max_bc_runs_per_tenant": 10}))) as test_client:
        yield test_client


def test_create_writes_the_record_and_marker_and_queues_the_run(
    client: TestClient, s3_store: S3Store, redis_db: Redis, settings: Settings
) -> None:
    dataset(s3_store, "grasps")
    run = create(client)
    assert run["status"] == "queued" and run["evaluations"] == [] and "tenant" not in run
    assert run["spec"]["datasets"] == [{"id": "grasps", "weight": 1.0}]
    record = stored(s3_store, run["run_id"])
    assert (record.tenant, record.status) == ("alpha", "queued")
    assert s3_store.exists(layout.tenant_marker_key("alpha", "bc-runs", run["run_id"]))
    assert Queue(BC_QUEUE, connection=redis_db).job_ids == [bc_task_id(run["run_id"])]
    job = Job.fetch(bc_task_id(run["run_id"]), connection=redis_db)
    assert (job.func_name, job.args, job.origin) == (TASKS[BC_TASK], (run["run_id"],), "bc")
    assert job.timeout == settings.bc_timeout_s
    assert client.get(f"/bc-runs/{run['run_id']}", headers=auth()).json() == run


def test_every_dataset_must_be_the_tenants(client: TestClient, s3_store: S3Store, redis_db: Redis) -> None:
    dataset(s3_store, "grasps")
    dataset(s3_store, "demos", tenant="beta")  # beta's: alpha has no "demos"
    response = client.post("/bc-runs", json=body("grasps", "demos"), headers=auth())
    assert response.status_code == 422
    [error] = response.json()["detail"]
    assert error["loc"] == ["body", "datasets", 1, "id"] and "no dataset 'demos'" in error["msg"]
    assert Queue(BC_QUEUE, connection=redis_db).count == 0
    assert list(s3_store.list(layout.tenant_prefix("alpha", "bc-runs"))) == []
    assert create(client, "beta", datasets=[{"id": "demos"}])["status"] == "queued"


def test_a_mix_too_large_to_decode_is_refused_naming_the_limit(settings: Settings, s3_store: S3Store) -> None:
    from services.api.main import create_app

    prefix = layout.dataset_prefix(layout.tenant_dataset_id("alpha", "big"))
    s3_store.put_json(prefix + "manifest.json", {"info": {"total_frames": 200_000}})  # 4,650 episodes of 43
    with TestClient(create_app(settings.model_copy(update={"bc_max_decoded_gb": 4.0}))) as small:
        response = small.post("/bc-runs", json=body("big"), headers=auth())
        assert response.status_code == 422
        [error] = response.json()["detail"]
        assert error["loc"] == ["body", "datasets"]
        assert "200,000 frames decoded at 96 px take 5.5 GB" in error["msg"] and "bc_max_decoded_gb (4)" in error["msg"]
        # At 64 px the same mix takes 2.5 GB and is accepted.
        assert (
            small.post("/bc-runs", json=body("big", inputs={"image_size": 64, "crop": 56}), headers=auth()).status_code
            == 202
        )


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "no BC run"),
        ("other-tenant", "no BC run"),
        ("failed", "only a succeeded run can be continued"),
        ("other-model", "other model"),
        ("other-inputs", "other inputs"),
    ],
)
def test_init_from_must_be_a_succeeded_run_of_the_tenants_that_fits(
    client: TestClient, s3_store: S3Store, case: str, message: str
) -> None:
    dataset(s3_store, "grasps")
    earlier = "bc-000000000001-00000001"
    if case != "missing":
        finished_run(
            s3_store,
            earlier,
            tenant="beta" if case == "other-tenant" else "alpha",
            status="failed" if case == "failed" else "succeeded",
            **({"model": {"keypoints": 16}} if case == "other-model" else {}),
            **({"inputs": {"proprioception": False}} if case == "other-inputs" else {}),
        )
    response = client.post("/bc-runs", json=body(init_from=earlier), headers=auth())
    assert response.status_code == 422, response.text
    [error] = response.json()["detail"]
    assert error["loc"] == ["body", "init_from"] and message in error["msg"]


def test_init_from_a_fitting_run_continues_it(client: TestClient, s3_store: S3Store) -> None:
    dataset(s3_store, "grasps")
    finished_run(s3_store, "bc-000000000001-00000001", model={"keypoints": 16})
    run = create(client, init_from="bc-000000000001-00000001", model={"keypoints": 16})
    assert stored(s3_store, run["run_id"]).spec.init_from == "bc-000000000001-00000001"


def test_tenants_see_only_their_own_runs(client: TestClient, s3_store: S3Store) -> None:
    dataset(s3_store, "grasps")
    run = create(client)
    for method, path in (("get", f"/bc-runs/{run['run_id']}"), ("post", f"/bc-runs/{run['run_id']}/cancel")):
        response = client.request(method, path, headers=auth("beta"))
        assert response.status_code == 404 and response.json()["detail"] == f"no BC run {run['run_id']!r}"
    assert client.get("/bc-runs", headers=auth("beta")).json() == {"items": [], "next_cursor": None}
    assert stored(s3_store, run["run_id"]).status == "queued"


def test_list_newest_first_with_pagination_and_status_filter(roomy: TestClient, s3_store: S3Store) -> None:
    dataset(s3_store, "grasps")
    ids = [create(roomy)["run_id"] for _ in range(3)]
    roomy.post(f"/bc-runs/{ids[1]}/cancel", headers=auth())
    first = roomy.get("/bc-runs?limit=2", headers=auth()).json()
    assert [r["run_id"] for r in first["items"]] == ids[:0:-1] and first["next_cursor"] == ids[1]
    rest = roomy.get(f"/bc-runs?limit=2&cursor={first['next_cursor']}", headers=auth()).json()
    assert [r["run_id"] for r in rest["items"]] == ids[:1] and rest["next_cursor"] is None
    queued = roomy.get("/bc-runs?status=queued", headers=auth()).json()["items"]
    assert [r["run_id"] for r in queued] == [ids[2], ids[0]]
    cancelled = roomy.get("/bc-runs?status=cancelled", headers=auth()).json()["items"]
    assert [(r["run_id"], r["status"]) for r in cancelled] == [(ids[1], "cancelled")]
    assert roomy.get("/bc-runs?status=nope", headers=auth()).status_code == 422


def test_cancel_a_queued_run_ends_it_and_takes_it_off_the_queue(
    client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    dataset(s3_store, "grasps")
    run = create(client)
    response = client.post(f"/bc-runs/{run['run_id']}/cancel", headers=auth())
    assert response.status_code == 200 and response.json()["status"] == "cancelled"
    record = stored(s3_store, run["run_id"])
    assert record.status == "cancelled" and record.finished_at is not None and record.tenant == "alpha"
    assert Job.fetch(bc_task_id(run["run_id"]), connection=redis_db).get_status() == JobStatus.CANCELED
    assert Queue(BC_QUEUE, connection=redis_db).count == 0
    assert redis_db.exists(bc_cancel_key(run["run_id"]))
    again = client.post(f"/bc-runs/{run['run_id']}/cancel", headers=auth())
    assert again.status_code == 409 and "already ended (cancelled)" in again.json()["detail"]


def test_cancel_a_running_run_sets_its_flag_and_an_ended_one_is_409(
    client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    running, lost, done = "bc-000000000001-00000001", "bc-000000000003-00000003", "bc-000000000002-00000002"
    for run_id in (running, lost):
        finished_run(s3_store, run_id, status="running")
    finished_run(s3_store, done, status="succeeded")
    queue = Queue(BC_QUEUE, connection=redis_db)
    queue.enqueue("tests.services.rq_tasks.outlive_the_heartbeat_ttl", 1, job_id=bc_task_id(running))
    Job.fetch(bc_task_id(running), connection=redis_db).set_status(JobStatus.STARTED)  # its trainer runs it
    response = client.post(f"/bc-runs/{running}/cancel", headers=auth())
    assert response.status_code == 200 and response.json()["status"] == "running"  # the trainer ends it
    assert redis_db.exists(bc_cancel_key(running)) and stored(s3_store, running).status == "running"
    gone = client.post(f"/bc-runs/{lost}/cancel", headers=auth())  # its trainer was killed: nobody else ends it
    assert gone.status_code == 200 and gone.json()["status"] == "cancelled"
    ended = client.post(f"/bc-runs/{done}/cancel", headers=auth())
    assert ended.status_code == 409 and "already ended (succeeded)" in ended.json()["detail"]
    assert not redis_db.exists(bc_cancel_key(done))


def test_past_the_tenants_limit_post_is_429_with_retry_after(
    client: TestClient, s3_store: S3Store, redis_db: Redis, settings: Settings
) -> None:
    dataset(s3_store, "grasps")
    dataset(s3_store, "grasps", tenant="beta")
    first, _ = create(client), create(client)  # the limit is 2
    busy = client.post("/bc-runs", json=body(), headers=auth())
    assert busy.status_code == 429 and busy.headers["Retry-After"] == str(settings.busy_retry_after_s)
    assert "2 of your BC runs are queued or running (limit 2, max_bc_runs_per_tenant)" in busy.json()["detail"]
    assert len(list(s3_store.list(layout.tenant_prefix("alpha", "bc-runs")))) == 2
    create(client, "beta")  # beta has room
    client.post(f"/bc-runs/{first['run_id']}/cancel", headers=auth())  # an ended run frees its place
    third = create(client)
    # A run whose RQ job was lost (a Redis flush, a killed trainer) holds no place either.
    Job.fetch(bc_task_id(third["run_id"]), connection=redis_db).delete()
    create(client)


def test_concurrent_posts_never_pass_the_limit(client: TestClient, s3_store: S3Store) -> None:
    dataset(s3_store, "grasps")
    codes: list[int] = []

    def post() -> None:
        codes.append(client.post("/bc-runs", json=body(), headers=auth()).status_code)

    threads = [threading.Thread(target=post) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(codes) == [202, 202, 429, 429, 429, 429]


def test_idempotency_key_same_body_same_run_other_body_refused(
    client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    dataset(s3_store, "grasps")
    dataset(s3_store, "grasps", tenant="beta")
    key = {"Idempotency-Key": "bc-7"}
    run = create(client, headers=key)
    create(client)  # the tenant is at its limit now; a replay is still answered
    replay = client.post("/bc-runs", json=body(), headers={**auth(), **key})
    assert replay.status_code == 202 and replay.headers["Idempotent-Replayed"] == "true"
    assert replay.json()["run_id"] == run["run_id"]
    assert len(Queue(BC_QUEUE, connection=redis_db).job_ids) == 2
    other = client.post("/bc-runs", json=body(seed=1), headers={**auth(), **key})
    assert other.status_code == 422
    [error] = other.json()["detail"]
    assert error["loc"] == ["header", "Idempotency-Key"] and run["run_id"] in error["msg"]
    assert create(client, "beta", headers=key)["run_id"] != run["run_id"]  # keys are per tenant


def test_a_refused_post_leaves_its_idempotency_key_free(client: TestClient, s3_store: S3Store) -> None:
    key = {"Idempotency-Key": "bc-8"}
    assert client.post("/bc-runs", json=body(), headers={**auth(), **key}).status_code == 422  # no dataset yet
    dataset(s3_store, "grasps")
    assert create(client, headers=key)["status"] == "queued"
