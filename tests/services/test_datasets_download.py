"""GET /datasets/{id}/files and the SDK's download against real S3 (SeaweedFS): presigned URLs for every listed
file, a clear 501 on a server whose store is a local folder, and downloads that stay inside their folder and
never leave a partial or corrupt file under its real name."""

import hashlib
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl, urlsplit

import httpx
import pytest
from dexfactory.datasets import layout
from dexfactory.settings import Settings
from dexfactory.storage import ObjectStore, S3Store
from dexfactory_sdk import Client
from fastapi.testclient import TestClient
from pydantic import SecretStr

from tests.conftest import FACTORY_BUCKET, FACTORY_PREFIX, S3Server
from tests.services.conftest import KEYS, auth


def put_dataset(store: ObjectStore, files: dict[str, bytes], *, wrong_sha: frozenset[str] = frozenset()) -> None:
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


def test_the_expiry_the_api_sets_is_the_one_the_server_enforces(
    settings: Settings, s3_server: S3Server, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On SeaweedFS, with the identities `make up` gives the factory: the API signs every URL with the presign
    identity for ``presign_expiry_s``, and the server serves it until then and refuses it after. The signer's
    clock is set back so that the 60 s end a few seconds from now."""
    import minio.time

    from services.api.main import create_app

    services, presign = s3_server.services, s3_server.presign
    factory = settings.model_copy(
        update={
            "store_uri": f"s3://{FACTORY_BUCKET}/{FACTORY_PREFIX}", "presign_expiry_s": 60,
            "s3_access_key": services.access_key, "s3_secret_key": SecretStr(services.secret_key),
            "s3_presign_access_key": presign.access_key, "s3_presign_secret_key": SecretStr(presign.secret_key),
        }
    )  # fmt: skip
    put_dataset(factory.open_store(), {"data/chunk-000/file-000.parquet": b"rows"})
    with TestClient(create_app(factory)) as client:
        asked = datetime.now(UTC)
        listed = client.get("/datasets/grasps/files", headers=auth()).json()
        assert abs((datetime.fromisoformat(listed["expires_at"]) - asked).total_seconds() - 60) < 2
        left_s = 4.0
        clock = minio.time.utcnow
        monkeypatch.setattr(minio.time, "utcnow", lambda: clock() - timedelta(seconds=60 - left_s))
        files = client.get("/datasets/grasps/files", headers=auth()).json()["files"]
    ends = []
    for file in files:
        query = dict(parse_qsl(urlsplit(file["url"]).query))
        assert query["X-Amz-Expires"] == "60" and query["X-Amz-Credential"].startswith(presign.access_key + "/")
        signed = datetime.strptime(query["X-Amz-Date"], "%Y%m%dT%H%M%SZ").replace(tzinfo=UTC)
        assert signed < datetime.now(UTC) - timedelta(seconds=60 - left_s - 2)  # signed as if a minute ago
        ends.append(signed + timedelta(seconds=60))
        assert httpx.get(file["url"]).status_code == 200
    assert max(ends) < datetime.now(UTC) + timedelta(seconds=left_s)
    time.sleep(max(0.0, (max(ends) - datetime.now(UTC)).total_seconds()) + 1.0)
    for file in files:
        expired = httpx.get(file["url"])
        assert expired.status_code == 403 and "expired" in expired.text
