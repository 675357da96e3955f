"""POST /evaluations: the record and the RQ job on ``bc``; policies checked (exists, the tenant's, trained);
the cost limit; the per-tenant limit of queued or running evaluations (429); cancel; another tenant's
evaluation is a 404."""

import threading
from typing import Any

from dexfactory.bc.evaluation_record import EvaluationRecord, evaluation_key
from dexfactory.bc.record import BCRunRecord, bc_run_key
from dexfactory.bc.spec import BCRunSpec
from dexfactory.jobs.queue import BC_QUEUE, evaluation_task_id
from dexfactory.jobs.record import now
from dexfactory.jobs.redis_keys import evaluation_cancel_key
from dexfactory.runs import RunStatus
from dexfactory.settings import Settings
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from redis import Redis
from rq import Queue
from rq.job import Job, JobStatus

from tests.services.conftest import auth
from tests.services.test_api_jobs import trained_policy

BOX = {"a1": 0.045, "a2": 0.02, "a3": 0.05, "eps1": 0.1, "eps2": 0.1}
BC_RUN = "bc-000000000001-0000abcd"


def body(**overrides: Any) -> dict[str, Any]:
    request: dict[str, Any] = {
        "policy": {"kind": "reference"},
        "objects": [{"name": "orange_box", "group": "ID", "shape": BOX, "rgb": [1.0, 0.5, 0.05], "density_kg_m3": 400}],
        "domain": "heldout",
        "trials_per_object": 2,
        "seed": 0,
    }
    request.update(overrides)
    return request


def bc_run(s3_store: S3Store, run_id: str, tenant: str = "alpha", status: str = "succeeded") -> None:
    checkpoint = {"key": f"bc-runs/{run_id}/policy.pt", "sha256": "0" * 64, "size": 1}
    record = BCRunRecord(
        run_id=run_id, tenant=tenant, status=status, spec=BCRunSpec.model_validate({"datasets": [{"id": "sim"}]}),
        created_at=now(), checkpoint=checkpoint if status == "succeeded" else None,
    )  # fmt: skip
    s3_store.put_json(bc_run_key(run_id), record.model_dump(mode="json"))


def test_create_writes_the_record_and_queues_the_evaluation(
    client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    response = client.post("/evaluations", json=body(), headers=auth())
    assert response.status_code == 202, response.text
    evaluation = response.json()
    evaluation_id = evaluation["evaluation_id"]
    assert response.headers["Location"] == f"/evaluations/{evaluation_id}"
    assert evaluation["status"] == "queued" and evaluation["progress"] == {"trials_done": 0, "trials_total": 2}
    record = s3_store.get_json(f"evaluations/{evaluation_id}/evaluation.json")
    assert record["tenant"] == "alpha" and record["spec"]["domain"] == "heldout"
    (job,) = Queue("bc", connection=redis_db).jobs
    assert job.func_name == "services.bc_trainer.evaluation_task.run_evaluation" and job.args == (evaluation_id,)
    assert client.get(f"/evaluations/{evaluation_id}", headers=auth()).json() == evaluation
    listed = client.get("/evaluations", headers=auth()).json()["items"]
    assert [e["evaluation_id"] for e in listed] == [evaluation_id]
    # Another tenant's evaluation does not exist for this one.
    assert client.get(f"/evaluations/{evaluation_id}", headers=auth("beta")).status_code == 404
    assert client.get("/evaluations", headers=auth("beta")).json()["items"] == []


def test_the_policy_must_exist_be_the_tenants_and_be_trained(client: TestClient, s3_store: S3Store) -> None:
    def post(policy: dict[str, Any], tenant: str = "alpha") -> Any:
        return client.post("/evaluations", json=body(policy=policy), headers=auth(tenant))

    assert post({"kind": "residual", "id": "default"}).status_code == 202  # the shipped one: everyone's
    missing = post({"kind": "residual", "id": "pol-missing"})
    assert missing.status_code == 422 and "no policy 'pol-missing'" in missing.json()["detail"][0]["msg"]
    for kind in ("bc", "residual"):  # an id no record can have: not found, not a 500 (found by schemathesis)
        assert "no " in post({"kind": kind, "id": ":"}).json()["detail"][0]["msg"]
    trained_policy(s3_store, "pol-trained")
    assert post({"kind": "residual", "id": "pol-trained"}).status_code == 202
    assert post({"kind": "residual", "id": "pol-trained"}, "beta").status_code == 422
    trained_policy(s3_store, "pol-late", status="running")
    assert "'running'" in post({"kind": "residual", "id": "pol-late"}).json()["detail"][0]["msg"]

    unknown = post({"kind": "bc", "id": BC_RUN})
    assert unknown.status_code == 422 and unknown.json()["detail"][0]["loc"] == ["body", "policy", "id"]
    bc_run(s3_store, BC_RUN)
    assert post({"kind": "bc", "id": BC_RUN}).status_code == 202
    assert post({"kind": "bc", "id": BC_RUN}, "beta").status_code == 422  # another tenant's run
    bc_run(s3_store, "bc-000000000002-0000abcd", status="running")
    assert "'running'" in post({"kind": "bc", "id": "bc-000000000002-0000abcd"}).json()["detail"][0]["msg"]
    assert post({"kind": "bc"}).status_code == 422  # no id


def test_the_cost_is_bounded(client: TestClient) -> None:
    objects = [{**body()["objects"][0], "name": f"box{i}"} for i in range(11)]  # 11 × 200 > 2,000
    refused = client.post("/evaluations", json=body(objects=objects, trials_per_object=200), headers=auth())
    assert refused.status_code == 422
    assert "max_evaluation_trials" in refused.json()["detail"][0]["msg"]
    assert client.get("/evaluations/eval-000000000000-00000000", headers=auth()).status_code == 404


def test_a_bc_policy_of_another_hand_is_refused(client: TestClient, s3_store: S3Store) -> None:
    bc_run(s3_store, BC_RUN)
    record = s3_store.get_json(bc_run_key(BC_RUN))
    s3_store.put_json(bc_run_key(BC_RUN), {**record, "data_signature": {"hand": "shadow_lite", "fps": 10}})
    refused = client.post("/evaluations", json=body(policy={"kind": "bc", "id": BC_RUN}), headers=auth())
    assert refused.status_code == 422 and "trained on shadow_lite data" in refused.json()["detail"][0]["msg"]


def create(client: TestClient, tenant: str = "alpha") -> dict[str, Any]:
    response = client.post("/evaluations", json=body(), headers=auth(tenant))
    assert response.status_code == 202, response.text
    created: dict[str, Any] = response.json()
    return created


def stored(s3_store: S3Store, evaluation_id: str) -> EvaluationRecord:
    return EvaluationRecord.model_validate(s3_store.get_json(evaluation_key(evaluation_id)))


def test_cancel_a_queued_evaluation_ends_it_and_takes_it_off_the_queue(
    client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    evaluation_id = create(client)["evaluation_id"]
    assert client.post(f"/evaluations/{evaluation_id}/cancel", headers=auth("beta")).status_code == 404
    assert stored(s3_store, evaluation_id).status == "queued"  # another tenant's cancel changed nothing
    response = client.post(f"/evaluations/{evaluation_id}/cancel", headers=auth())
    assert response.status_code == 200 and response.json()["status"] == "cancelled"
    record = stored(s3_store, evaluation_id)
    assert record.status == "cancelled" and record.finished_at is not None and record.tenant == "alpha"
    assert Job.fetch(evaluation_task_id(evaluation_id), connection=redis_db).get_status() == JobStatus.CANCELED
    assert Queue(BC_QUEUE, connection=redis_db).count == 0
    assert redis_db.exists(evaluation_cancel_key(evaluation_id))
    assert client.get(f"/evaluations/{evaluation_id}", headers=auth()).json()["status"] == "cancelled"
    again = client.post(f"/evaluations/{evaluation_id}/cancel", headers=auth())
    assert again.status_code == 409 and "already ended (cancelled)" in again.json()["detail"]
    missing = client.post("/evaluations/eval-000000000000-00000000/cancel", headers=auth())
    assert missing.status_code == 404


def test_cancel_a_running_evaluation_sets_its_flag_and_an_ended_one_is_409(
    client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    running, lost, done = (create(client)["evaluation_id"] for _ in range(3))
    for evaluation_id in (running, lost):
        record = stored(s3_store, evaluation_id).model_copy(update={"status": RunStatus.running, "started_at": now()})
        s3_store.put_json(evaluation_key(evaluation_id), record.model_dump(mode="json"))
    Job.fetch(evaluation_task_id(running), connection=redis_db).set_status(JobStatus.STARTED)  # a worker runs it
    Job.fetch(evaluation_task_id(lost), connection=redis_db).delete()  # its worker was killed, Redis lost it
    finished = stored(s3_store, done).model_copy(update={"status": RunStatus.succeeded, "finished_at": now()})
    s3_store.put_json(evaluation_key(done), finished.model_dump(mode="json"))

    response = client.post(f"/evaluations/{running}/cancel", headers=auth())
    assert response.status_code == 200 and response.json()["status"] == "running"  # the worker ends it
    assert redis_db.exists(evaluation_cancel_key(running)) and stored(s3_store, running).status == "running"
    gone = client.post(f"/evaluations/{lost}/cancel", headers=auth())  # nobody else would end it
    assert gone.status_code == 200 and gone.json()["status"] == "cancelled"
    ended = client.post(f"/evaluations/{done}/cancel", headers=auth())
    assert ended.status_code == 409
    assert ended.json()["detail"] == f"evaluation {done} has already ended (succeeded): nothing to cancel"
    assert not redis_db.exists(evaluation_cancel_key(done)) and stored(s3_store, done).status == "succeeded"


def test_past_the_tenants_limit_post_is_429_with_retry_after(
    client: TestClient, s3_store: S3Store, redis_db: Redis, settings: Settings
) -> None:
    limit = settings.max_evaluations_per_tenant
    first, *_, last = (create(client)["evaluation_id"] for _ in range(limit))
    busy = client.post("/evaluations", json=body(), headers=auth())
    assert busy.status_code == 429 and busy.headers["Retry-After"] == str(settings.busy_retry_after_s)
    assert busy.json()["detail"] == (
        f"{limit} of your evaluations are queued or running (limit {limit}, max_evaluations_per_tenant): "
        "retry once one has ended, or cancel one"
    )
    assert len(list(s3_store.list("tenants/alpha/evaluations/"))) == limit  # the refused one left nothing
    create(client, "beta")  # beta has room
    client.post(f"/evaluations/{first}/cancel", headers=auth())  # an ended evaluation frees its place
    create(client)
    # One whose RQ job was lost (a Redis flush, a killed worker) holds no place either.
    Job.fetch(evaluation_task_id(last), connection=redis_db).delete()
    create(client)
    assert client.post("/evaluations", json=body(), headers=auth()).status_code == 429


def test_concurrent_posts_never_pass_the_limit(client: TestClient, settings: Settings) -> None:
    codes: list[int] = []

    def post() -> None:
        codes.append(client.post("/evaluations", json=body(), headers=auth()).status_code)

    threads = [threading.Thread(target=post) for _ in range(settings.max_evaluations_per_tenant + 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(codes) == [202] * settings.max_evaluations_per_tenant + [429, 429]
