"""POST /jobs's direct route (``CreateJobRoute``): a request in the usual form skips FastAPI's dependency
solving, and every answer, error or not, is the one FastAPI's own handler gives."""

import json
from typing import Any

import fastapi.routing
import pytest
from dexfactory.jobs.admission import staged_key
from fastapi.testclient import TestClient
from redis import Redis

from services.api.api.deps import api_key_auth
from tests.services.conftest import auth, job_body

#: A JSON content type the direct route leaves to FastAPI's handler.
VIA_FASTAPI = "application/json; charset=utf-8"
#: What differs between two jobs made from one body.
PER_JOB = {"job_id", "created_at", "updated_at", "idempotency_key"}


@pytest.fixture
def solved(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The request paths FastAPI's dependency solving ran for."""
    paths: list[str] = []
    real = fastapi.routing.solve_dependencies

    async def counted(**kwargs: Any) -> Any:
        paths.append(kwargs["request"].url.path)
        return await real(**kwargs)

    monkeypatch.setattr(fastapi.routing, "solve_dependencies", counted)
    return paths


def post(client: TestClient, body: bytes, content_type: str, headers: dict[str, str] | None = None) -> Any:
    return client.post("/jobs", content=body, headers={"Content-Type": content_type, **(headers or {})})


def test_both_handlers_make_the_same_job(client: TestClient, redis_db: Redis, solved: list[str]) -> None:
    body = json.dumps(job_body(seed=5)).encode()
    direct = post(client, body, "application/json", {**auth(), "Idempotency-Key": "direct"})
    assert direct.status_code == 202, direct.text
    assert solved == []  # the usual request took the direct route
    standard = post(client, body, VIA_FASTAPI, {**auth(), "Idempotency-Key": "standard"})
    assert standard.status_code == 202, standard.text
    assert solved == ["/jobs"]

    def without_ids(view: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in view.items() if k not in PER_JOB}

    a, b = direct.json(), standard.json()
    assert (a["idempotency_key"], b["idempotency_key"]) == ("direct", "standard")
    assert without_ids(a) == without_ids(b) and a["job_id"] != b["job_id"]
    staged = [json.loads(redis_db.get(staged_key(view["job_id"])) or b"null") for view in (a, b)]
    assert without_ids(staged[0]) == without_ids(staged[1]) and staged[0]["tenant"] == "alpha"


BAD_SPEC = json.dumps(job_body(object_distribution={"eps1": {"kind": "constant", "value": 2.5}})).encode()
GOOD = json.dumps(job_body()).encode()


@pytest.mark.parametrize(
    ("body", "headers", "status"),
    [
        (b'{"num_trajectories": 8,', auth(), 422),  # JSON that breaks off
        (b'{"num_trajectories": 8,', {}, 422),  # the body is read before the key is checked
        (b"", auth(), 422),  # no body
        (b"[1, 2]", auth(), 422),  # JSON, not an object
        (BAD_SPEC, auth(), 422),
        (GOOD, {}, 401),
        (GOOD, {"Authorization": "Bearer not-a-key"}, 401),
        (GOOD, {**auth(), "Idempotency-Key": ""}, 422),
        (GOOD, {**auth(), "Idempotency-Key": "k" * 256}, 422),
        (BAD_SPEC, {**auth(), "Idempotency-Key": ""}, 422),  # both errors, in one answer
    ],
    ids=[
        "broken-json",
        "broken-json-no-key",
        "empty",
        "list",
        "invalid-spec",
        "no-key",
        "wrong-key",
        "empty-idempotency-key",
        "long-idempotency-key",
        "invalid-spec-and-key",
    ],
)
def test_errors_read_as_fastapi_writes_them(
    client: TestClient, body: bytes, headers: dict[str, str], status: int
) -> None:
    direct = post(client, body, "application/json", headers)
    standard = post(client, body, VIA_FASTAPI, headers)
    assert direct.status_code == standard.status_code == status, direct.text
    assert direct.json() == standard.json()
    assert direct.headers.get("www-authenticate") == standard.headers.get("www-authenticate")


def test_dependency_overrides_are_honoured(client: TestClient, solved: list[str]) -> None:
    app: Any = client.app
    app.dependency_overrides[api_key_auth] = lambda: "beta"
    try:
        response = post(client, GOOD, "application/json")  # no key: the override is the tenant
    finally:
        app.dependency_overrides.clear()
    assert response.status_code == 202, response.text
    assert solved == ["/jobs"]
    listed = client.get("/jobs", headers=auth("beta")).json()["items"]
    assert [job["job_id"] for job in listed] == [response.json()["job_id"]]
