"""Bearer API keys: 401 without a valid one; a tenant sees only its own jobs, datasets and policies."""

import pytest
from dexfactory.datasets import layout
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient

from tests.services.conftest import auth, job_body

PROTECTED = [
    ("get", "/jobs"),
    ("post", "/jobs"),
    ("get", "/jobs/job-000000000000-00000000"),
    ("post", "/jobs/job-000000000000-00000000/cancel"),
    ("get", "/datasets"),
    ("get", "/datasets/grasps"),
    ("get", "/datasets/grasps/files"),
    ("get", "/policies"),
    ("post", "/policies"),
    ("get", "/policies/pol-000000000000-00000000"),
    ("get", "/bc-runs"),
    ("post", "/bc-runs"),
    ("get", "/bc-runs/bc-000000000000-00000000"),
    ("post", "/bc-runs/bc-000000000000-00000000/cancel"),
]


@pytest.mark.parametrize(("method", "path"), PROTECTED, ids=[f"{m}-{n}" for n, (m, _) in enumerate(PROTECTED)])
def test_no_key_or_a_wrong_key_is_401(client: TestClient, method: str, path: str) -> None:
    missing = client.request(method, path, json=job_body())
    assert missing.status_code == 401 and missing.headers["WWW-Authenticate"].startswith("Bearer")
    assert "Bearer" in missing.json()["detail"]
    wrong = client.request(method, path, json=job_body(), headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401 and wrong.json()["detail"] == "invalid API key"
    basic = client.request(method, path, json=job_body(), headers={"Authorization": "Basic a2V5LWFscGhh"})
    assert basic.status_code == 401


def test_health_needs_no_key(client: TestClient) -> None:
    assert client.get("/healthz").status_code == 200 and client.get("/metrics").status_code == 200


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
    # A dataset as the finalize task leaves it: the manifest under the tenant's namespace, and its marker.
    prefix = layout.dataset_prefix(layout.tenant_dataset_id("alpha", "grasps"))
    s3_store.put_bytes(prefix + "data/chunk-000/file-000.parquet", b"rows")
    s3_store.put_json(
        prefix + "manifest.json",
        {
            "dataset_id": "alpha/grasps", "kind": "accepted", "created_at": "2026-01-01T00:00:00Z",
            "updated_at": "2026-01-01T00:00:00Z", "code_version": "test", "info": {"total_episodes": 1},
            "counts": {"episodes": 1}, "policies": ["reference"], "cameras": [], "tasks": ["t"], "jobs": [],
            "files": {"data/chunk-000/file-000.parquet": {"sha256": "x", "size": 4}},
        },
    )  # fmt: skip
    s3_store.put_json(
        layout.tenant_marker_key("alpha", "datasets", "grasps"),
        {"dataset_id": "grasps", "episodes": 1, "frames": 9, "yield": 0.5, "jobs": [],
         "created_at": "2026-01-01T00:00:00Z", "updated_at": "2026-01-01T00:00:00Z"},
    )  # fmt: skip
    assert client.get("/datasets/grasps", headers=auth("alpha")).json()["dataset_id"] == "grasps"
    assert [d["dataset_id"] for d in client.get("/datasets", headers=auth("alpha")).json()["items"]] == ["grasps"]
    files = client.get("/datasets/grasps/files", headers=auth("alpha")).json()["files"]
    assert [f["path"] for f in files] == ["data/chunk-000/file-000.parquet", "manifest.json"]
    for path in ("/datasets/grasps", "/datasets/grasps/files"):
        response = client.get(path, headers=auth("beta"))
        assert response.status_code == 404 and response.json()["detail"] == "no dataset 'grasps'"
    assert client.get("/datasets", headers=auth("beta")).json()["items"] == []
