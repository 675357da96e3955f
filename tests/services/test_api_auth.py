"""Bearer API keys: every route but health is a 401 without a valid key (the routes read from the app's route
table); keys are kept as SHA-256 hashes, several per tenant, compared in constant time; /metrics has its own
token and is off without one; /readyz and 503s name no host; a tenant sees only its own jobs, datasets and
policies (every route of every resource kind: ``test_isolation.py``)."""

import hashlib
import hmac
import json
import re
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from dexfactory.datasets import layout
from dexfactory.settings import Settings, hash_api_key
from dexfactory.storage import S3Store
from fastapi.routing import APIRoute, iter_route_contexts
from fastapi.testclient import TestClient
from pydantic import SecretStr, ValidationError

from services.local_stack import settings_env
from tests.conftest import S3Server
from tests.services.conftest import KEYS, REDIS_URL, auth, job_body

#: Routes anyone may call: liveness and readiness. /metrics has a token of its own (tested below).
PUBLIC = {("GET", "/healthz"), ("GET", "/readyz")}
METRICS = ("GET", "/metrics")
#: A value of the right form for each path parameter a route may have (a new one: add it here).
PATH_VALUES = {
    "job_id": "job-000000000000-00000000",
    "dataset_id": "grasps",
    "policy_id": "pol-000000000000-00000000",
    "run_id": "bc-000000000000-00000000",
    "evaluation_id": "eval-000000000000-00000000",
    "path": "manifest.json",
    "object_index": "0",
    "object_id": "obj-000000000000-00000000",
}


def api_routes() -> list[tuple[str, str, list[str]]]:
    """(method, path template, path parameters) of every operation of the app, read from its route table."""
    from services.api.main import create_app

    app = create_app(Settings(store_uri="/nonexistent/never-opened", redis_url=REDIS_URL))
    routes = []
    for context in iter_route_contexts(app.routes):
        route = context.original_route
        if isinstance(route, APIRoute):
            names = [p.name for p in route.dependant.path_params]
            routes.extend((method, str(context.path_format), names) for method in sorted(route.methods))
    return routes


PROTECTED = [(m, p, names) for m, p, names in api_routes() if (m, p) not in PUBLIC and (m, p) != METRICS]


def _id(method: str, path: str) -> str:
    """A test id that is also a valid bucket name (the s3_store fixture names its bucket after the test)."""
    return f"{method}{path}".lower().translate(str.maketrans("/_{}:", "-----")).strip("-").replace("--", "-")


def concrete(path: str, names: list[str]) -> str:
    for name in names:
        assert name in PATH_VALUES, f"{path}: no example value for the path parameter {name!r}; add one to PATH_VALUES"
        path = path.replace("{" + name + "}", PATH_VALUES[name])
    return path


def test_the_route_table_is_read() -> None:
    operations = {(m, p) for m, p, _ in api_routes()}
    assert PUBLIC | {METRICS} <= operations and ("POST", "/jobs") in operations
    assert len(PROTECTED) >= 20


@pytest.mark.parametrize(
    ("method", "path", "names"), PROTECTED, ids=[f"{i:02d}-{_id(m, p)}" for i, (m, p, _) in enumerate(PROTECTED)]
)
def test_no_key_or_a_wrong_key_is_401(client: TestClient, method: str, path: str, names: list[str]) -> None:
    url = concrete(path, names)
    missing = client.request(method, url, json=job_body())
    assert missing.status_code == 401 and missing.headers["WWW-Authenticate"].startswith("Bearer")
    assert "Bearer" in missing.json()["detail"]
    wrong = client.request(method, url, json=job_body(), headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401 and wrong.json()["detail"] == "invalid API key"
    basic = client.request(method, url, json=job_body(), headers={"Authorization": "Basic a2V5LWFscGhh"})
    assert basic.status_code == 401
    # A key's hash is not a key.
    hashed = client.request(
        method, url, json=job_body(), headers={"Authorization": f"Bearer {hash_api_key(KEYS['alpha'])}"}
    )
    assert hashed.status_code == 401


def test_health_needs_no_key_and_metrics_are_off_by_default(client: TestClient) -> None:
    assert client.get("/healthz").status_code == 200 and client.get("/readyz").status_code == 200
    off = client.get("/metrics", headers=auth())  # not even with an API key
    assert off.status_code == 404 and "DEXFACTORY_METRICS_TOKEN" in off.json()["detail"]


def test_metrics_take_their_own_token(settings: Settings) -> None:
    from services.api.main import create_app

    with TestClient(create_app(settings.model_copy(update={"metrics_token": SecretStr("scrape-me")}))) as client:
        assert client.get("/metrics").status_code == 401
        assert client.get("/metrics", headers=auth()).status_code == 401  # a tenant's key is not the token
        assert client.get("/metrics", headers={"Authorization": "Bearer scrape-mE"}).status_code == 401
        scraped = client.get("/metrics", headers={"Authorization": "Bearer scrape-me"})
        assert scraped.status_code == 200 and "dexfactory_http_requests_total" in scraped.text
    with_token = settings.model_copy(update={"metrics_token": SecretStr("scrape-me")})
    assert "scrape-me" not in repr(with_token)
    assert settings_env(with_token)["DEXFACTORY_METRICS_TOKEN"] == "scrape-me"  # what `make up` hands a child


def test_keys_are_kept_hashed_never_in_clear(settings: Settings) -> None:
    assert set(settings.api_keys) == {hash_api_key(k) for k in KEYS.values()}
    assert all(re.fullmatch(r"sha256:[0-9a-f]{64}", k) for k in settings.api_keys)
    env = settings_env(settings)  # what `make up` hands the API and the workers
    shown = [repr(settings), str(settings), settings.model_dump_json(), json.dumps(env)]
    for key in KEYS.values():
        assert not any(key in text for text in shown)
    assert Settings(api_keys=json.loads(env["DEXFACTORY_API_KEYS"])).api_keys == settings.api_keys  # hashes stay
    # A bad entry is refused without printing the keys beside it.
    with pytest.raises(ValidationError) as refused:
        Settings(api_keys={"dxf-very-secret-key": "Not A Tenant"})
    assert "dxf-very-secret-key" not in str(refused.value) and "Not A Tenant" in str(refused.value)


def test_keys_from_the_environment_in_clear_or_hashed(monkeypatch: pytest.MonkeyPatch) -> None:
    hashed = "sha256:" + hashlib.sha256(b"key-two").hexdigest()
    monkeypatch.setenv("DEXFACTORY_API_KEYS", json.dumps({"key-one": "team", hashed: "team"}))
    assert Settings().api_keys == {hash_api_key("key-one"): "team", hashed: "team"}


@pytest.fixture
def rotating(settings: Settings) -> Iterator[TestClient]:
    """Tenant alpha with two active keys (the old one in clear, the new one given as its hash) and beta's."""
    from services.api.main import create_app

    keys = {KEYS["alpha"]: "alpha", hash_api_key("key-alpha-new-2"): "alpha", KEYS["beta"]: "beta"}
    with TestClient(create_app(settings.model_copy(update={"api_keys": Settings(api_keys=keys).api_keys}))) as c:
        yield c


def test_a_tenant_may_have_several_keys_for_rotation(rotating: TestClient) -> None:
    job = rotating.post("/jobs", json=job_body(), headers=auth("alpha")).json()
    new = {"Authorization": "Bearer key-alpha-new-2"}
    assert rotating.get(f"/jobs/{job['job_id']}", headers=new).status_code == 200  # the same tenant
    assert rotating.get(f"/jobs/{job['job_id']}", headers=auth("beta")).status_code == 404


def test_every_key_is_compared_in_constant_time(rotating: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    from services.api.api import deps

    compared: list[tuple[int, int]] = []
    real = hmac.compare_digest

    def spy(a: bytes, b: bytes) -> bool:
        compared.append((len(a), len(b)))
        return real(a, b)

    monkeypatch.setattr(deps.hmac, "compare_digest", spy)
    for headers in (auth("alpha"), {"Authorization": "Bearer a-wrong-key-of-another-length"}):
        compared.clear()
        rotating.get("/jobs", headers=headers)
        assert compared == [(32, 32)] * 3  # digests, never the keys; every key, even after a match


def test_unavailable_dependencies_name_no_host(settings: Settings, caplog: pytest.LogCaptureFixture) -> None:
    from services.api.main import create_app

    dead = settings.model_copy(update={"redis_url": "redis://127.0.0.1:1/0"})
    with TestClient(create_app(dead)) as client:
        ready = client.get("/readyz")
        assert ready.status_code == 503 and ready.json()["checks"] == {"redis": "unavailable", "store": "ok"}
        busy = client.post("/jobs", json=job_body(), headers=auth())
        assert busy.status_code == 503 and busy.json() == {"detail": "queue (Redis) unavailable; retry later"}
        for response in (ready, busy):
            assert "127.0.0.1" not in response.text and "Error" not in response.text
    assert "127.0.0.1:1" in caplog.text  # the details are in the server's log


def test_a_run_that_could_not_be_queued_names_no_host(
    client: TestClient, s3_store: S3Store, monkeypatch: pytest.MonkeyPatch
) -> None:
    from redis.exceptions import ConnectionError as RedisConnectionError

    def down(*args: Any) -> None:
        raise RedisConnectionError("Error 111 connecting to 10.9.8.7:6379. Connection refused.")

    ctx = client.app.state.context  # type: ignore[attr-defined]
    monkeypatch.setattr(ctx.queue, "submit_bc", down)
    monkeypatch.setattr(ctx.queue, "submit_evaluation", down)
    s3_store.put_json(layout.dataset_prefix(layout.tenant_dataset_id("alpha", "grasps")) + "manifest.json", {})
    evaluation = {
        "policy": {"kind": "reference"},
        "trials_per_object": 1,
        "objects": [
            {
                "name": "box",
                "group": "ID",
                "shape": {"a1": 0.045, "a2": 0.02, "a3": 0.05, "eps1": 0.1, "eps2": 0.1},
                "rgb": [1.0, 0.5, 0.05],
                "density_kg_m3": 400,
            }
        ],
    }
    for path, body, key in (("/bc-runs", {"datasets": [{"id": "grasps"}]}, "bc-runs"),
                            ("/evaluations", evaluation, "evaluations")):  # fmt: skip
        response = client.post(path, json=body, headers=auth())
        assert response.status_code == 503 and "10.9.8.7" not in response.text, response.text
        (record_key,) = [k for k in s3_store.list(f"{key}/") if k.endswith(".json")]
        record = s3_store.get_json(record_key)
        assert record["status"] == "failed" and record["error"].startswith("not queued: the queue")
        assert "10.9.8.7" not in json.dumps(record)


def test_presigned_urls_expire_soon_and_may_be_signed_by_other_credentials(
    client: TestClient, settings: Settings, s3_store: S3Store, s3_server: S3Server
) -> None:
    assert Settings.model_fields["presign_expiry_s"].default == 900
    with pytest.raises(ValidationError):
        Settings(presign_expiry_s=7 * 24 * 3600)
    _put_dataset(s3_store, "alpha", "grasps")
    url = client.get("/datasets/grasps/files", headers=auth()).json()["files"][0]["url"]
    assert "X-Amz-Expires=900" in url
    from services.api.main import create_app

    reader = s3_server.reader  # reads, nothing else
    scoped = settings.model_copy(
        update={"s3_presign_access_key": reader.access_key, "s3_presign_secret_key": SecretStr(reader.secret_key)}
    )
    with TestClient(create_app(scoped)) as signer:
        files = signer.get("/datasets/grasps/files", headers=auth()).json()["files"]
    assert all(f"X-Amz-Credential={reader.access_key}%2F" in f["url"] for f in files)
    assert not any(settings.s3_access_key in f["url"] for f in files)
    assert [httpx.get(f["url"]).status_code for f in files] == [200] * len(files)


def _put_dataset(s3_store: S3Store, tenant: str, dataset_id: str) -> None:
    """A dataset as the finalize task leaves it: the manifest under the tenant's namespace, and its marker."""
    prefix = layout.dataset_prefix(layout.tenant_dataset_id(tenant, dataset_id))
    s3_store.put_bytes(prefix + "data/chunk-000/file-000.parquet", b"rows")
    s3_store.put_json(prefix + "manifest.json", _manifest(f"{tenant}/{dataset_id}"))
    s3_store.put_json(
        layout.tenant_marker_key(tenant, "datasets", dataset_id),
        {"dataset_id": dataset_id, "episodes": 1, "frames": 9, "yield": 0.5, "jobs": [],
         "created_at": "2026-01-01T00:00:00Z", "updated_at": "2026-01-01T00:00:00Z"},
    )  # fmt: skip


def _manifest(dataset_id: str) -> dict[str, Any]:
    return {
        "dataset_id": dataset_id, "kind": "accepted", "created_at": "2026-01-01T00:00:00Z",
        "updated_at": "2026-01-01T00:00:00Z", "code_version": "test", "info": {"total_episodes": 1},
        "counts": {"episodes": 1}, "policies": ["reference"], "cameras": [], "tasks": ["t"], "jobs": [],
        "files": {"data/chunk-000/file-000.parquet": {"sha256": "x", "size": 4}},
    }  # fmt: skip


def test_tenants_see_only_their_own_jobs(client: TestClient) -> None:
    job = client.post("/jobs", json=job_body(), headers=auth("alpha")).json()
    assert client.get(f"/jobs/{job['job_id']}", headers=auth("beta")).status_code == 404
    assert client.post(f"/jobs/{job['job_id']}/cancel", headers=auth("beta")).status_code == 404
    assert client.get("/jobs", headers=auth("beta")).json()["items"] == []
    assert [j["job_id"] for j in client.get("/jobs", headers=auth("alpha")).json()["items"]] == [job["job_id"]]


def test_tenants_see_only_their_own_policies(client: TestClient) -> None:
    policy = client.post("/policies", json={}, headers=auth("alpha")).json()
    assert client.get(f"/policies/{policy['policy_id']}", headers=auth("beta")).status_code == 404
    assert client.get("/policies", headers=auth("beta")).json()["items"] == []
    # Nor generate with them.
    response = client.post("/jobs", json=job_body(policy=policy["policy_id"]), headers=auth("beta"))
    assert response.status_code == 422 and "no policy" in response.json()["detail"][0]["msg"]


def test_tenants_see_only_their_own_datasets(client: TestClient, s3_store: S3Store) -> None:
    _put_dataset(s3_store, "alpha", "grasps")
    assert client.get("/datasets/grasps", headers=auth("alpha")).json()["dataset_id"] == "grasps"
    assert [d["dataset_id"] for d in client.get("/datasets", headers=auth("alpha")).json()["items"]] == ["grasps"]
    files = client.get("/datasets/grasps/files", headers=auth("alpha")).json()["files"]
    assert [f["path"] for f in files] == ["data/chunk-000/file-000.parquet", "manifest.json"]
    for path in ("/datasets/grasps", "/datasets/grasps/files"):
        response = client.get(path, headers=auth("beta"))
        assert response.status_code == 404 and response.json()["detail"] == "no dataset 'grasps'"
    assert client.get("/datasets", headers=auth("beta")).json()["items"] == []
