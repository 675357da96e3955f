"""GET /datasets/{id}/files and the SDK's download against real S3 (moto): presigned URLs for every listed
file, a clear 501 on a server whose store is a local folder, and downloads that stay inside their folder and
never leave a partial or corrupt file under its real name."""

import hashlib
from pathlib import Path
from typing import Any

import httpx
import pytest
from dexfactory.datasets import layout
from dexfactory.settings import Settings
from dexfactory.storage import S3Store
from dexfactory_sdk import Client
from fastapi.testclient import TestClient

from tests.services.conftest import KEYS, auth


def put_dataset(store: S3Store, files: dict[str, bytes], *, wrong_sha: frozenset[str] = frozenset()) -> None:
    """A dataset of the tenant alpha named "grasps": the files and a manifest listing them."""
    prefix = layout.dataset_prefix(layout.tenant_dataset_id("alpha", "grasps"))
    listed = {}
    for path, data in files.items():
        store.put_bytes(prefix + path, data)
        sha = hashlib.sha256(data if path not in wrong_sha else b"other bytes").hexdigest()
        listed[path] = {"size": len(data), "sha256": sha}
    store.put_json(prefix + layout.MANIFEST_PATH, {"files": listed})


def test_every_listed_file_gets_a_working_url(client: TestClient, s3_store: S3Store) -> None:
    files = {f"data/chunk-000/file-{i:03d}.parquet": f"rows {i}".encode() for i in range(5)}
    put_dataset(s3_store, files)
    response = client.get("/datasets/grasps/files", headers=auth())
    assert response.status_code == 200, response.text
    listed = response.json()["files"]
    assert [f["path"] for f in listed] == [*sorted(files), "manifest.json"]
    for file in listed[:-1]:
        assert httpx.get(file["url"]).content == files[file["path"]]
    assert listed[-1]["size"] == len(httpx.get(listed[-1]["url"]).content)


def test_a_local_store_has_no_download_urls(settings: Settings, tmp_path: Path) -> None:
    from services.api.main import create_app

    local = settings.model_copy(update={"store_uri": str(tmp_path / "store")})
    with TestClient(create_app(local)) as client:
        response = client.get("/datasets/grasps/files", headers=auth())
    assert response.status_code == 501
    assert "local folder" in response.json()["detail"] and str(tmp_path) not in response.text


def test_download_is_atomic_and_hash_checked(client: TestClient, s3_store: S3Store, tmp_path: Path) -> None:
    put_dataset(
        s3_store, {"meta/info.json": b"{}", "data/x.parquet": b"corrupt"}, wrong_sha=frozenset({"data/x.parquet"})
    )
    sdk = Client("http://testserver", KEYS["alpha"], http=client)
    with pytest.raises(OSError, match="do not match"):
        sdk.download_dataset("grasps", tmp_path / "out")
    left = sorted(str(p.relative_to(tmp_path / "out")) for p in (tmp_path / "out").rglob("*") if p.is_file())
    assert "data/x.parquet" not in left and not [p for p in left if p.endswith(".part")]


@pytest.mark.parametrize("path", ["../escaped.txt", "/tmp/escaped.txt", "a/../../escaped.txt", "..\\escaped.txt"])
def test_download_refuses_paths_outside_the_target(tmp_path: Path, path: str) -> None:
    """A server (buggy or hostile) that names a file outside the dataset folder gets nothing written."""

    def api(request: httpx.Request) -> httpx.Response:
        file: dict[str, Any] = {"path": path, "size": 1, "sha256": None, "url": "http://127.0.0.1:1/never"}
        return httpx.Response(200, json={"dataset_id": "grasps", "expires_at": "2030-01-01T00:00:00Z", "files": [file]})

    http = httpx.Client(base_url="http://api", transport=httpx.MockTransport(api))
    with pytest.raises(ValueError, match="refusing dataset file path"):
        Client("http://api", "key", http=http).download_dataset("grasps", tmp_path / "target")
    assert not (tmp_path / "escaped.txt").exists() and not list(tmp_path.rglob("escaped.txt"))
