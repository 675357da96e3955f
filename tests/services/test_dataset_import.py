"""POST /datasets/import and POST /datasets/{id}/fit-skill-distribution against the real S3 endpoint."""

import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from dexfactory.config import RenderConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec, layout
from dexfactory.generation.embedded import run_job
from dexfactory.settings import Settings
from dexfactory.storage import LocalStore, S3Store
from fastapi.testclient import TestClient

from tests.services.conftest import auth


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small generated dataset (3 accepted episodes, 32 px, reference policy) to import from."""
    store = LocalStore(tmp_path_factory.mktemp("generated"))
    spec = GenerationSpec(
        num_trajectories=3,
        shard_size=3,
        render=RenderConfig(width=32, height=32),
        seed=5,
        policy="reference",
        dataset=DatasetTarget(id="teleop"),
    )
    run_job(spec, store)
    return store.root / "datasets" / "teleop"


@pytest.fixture
def import_root(tmp_path: Path, generated: Path) -> Path:
    """An import root holding the generated demos (without our manifest, as a team's would be) at demos/."""
    root = tmp_path / "imports"
    shutil.copytree(generated, root / "demos")
    (root / "demos" / layout.MANIFEST_PATH).unlink()
    return root


@pytest.fixture
def importer(settings: Settings, import_root: Path) -> Iterator[TestClient]:
    from services.api.main import create_app

    with TestClient(create_app(settings.model_copy(update={"import_root": str(import_root)}))) as test_client:
        yield test_client


def post(client: TestClient, source: str, dataset_id: str = "teleop") -> Any:
    return client.post("/datasets/import", json={"source": source, "dataset_id": dataset_id}, headers=auth())


def messages(response: Any) -> str:
    assert response.status_code == 422, response.text
    return " | ".join(e["msg"] for e in response.json()["detail"])


def test_a_good_import_is_listed_fitted_and_trainable(importer: TestClient, s3_store: S3Store) -> None:
    response = post(importer, "local:demos")
    assert response.status_code == 201, response.text
    assert response.headers["Location"] == "/datasets/teleop"
    manifest = response.json()
    assert manifest["dataset_id"] == "teleop" and manifest["counts"]["episodes"] == 3
    assert manifest["cameras"] == ["left"] and "data/chunk-000/file-000.parquet" in manifest["files"]
    prefix = layout.dataset_prefix(layout.tenant_dataset_id("alpha", "teleop"))
    assert s3_store.exists(prefix + layout.MANIFEST_PATH) and s3_store.exists(prefix + layout.INFO_PATH)

    listed = importer.get("/datasets", headers=auth()).json()["items"]
    assert [d["dataset_id"] for d in listed] == ["teleop"] and listed[0]["episodes"] == 3
    assert importer.get("/datasets/teleop", headers=auth()).status_code == 200
    assert importer.get("/datasets", headers=auth("beta")).json()["items"] == []

    fit = importer.post("/datasets/teleop/fit-skill-distribution", headers=auth())
    assert fit.status_code == 200, fit.text
    assert fit.json()["episodes"] == 3 and fit.json()["skill_distribution"]["elevation_deg"]["kind"] in {
        "normal",
        "uniform",
    }
    assert importer.post("/datasets/nothing/fit-skill-distribution", headers=auth()).status_code == 404

    run = importer.post("/bc-runs", json={"datasets": [{"id": "teleop"}]}, headers=auth())
    assert run.status_code == 202, run.text

    again = post(importer, "local:demos")
    assert again.status_code == 409 and "exists" in again.json()["detail"]


def test_a_malformed_dataset_is_refused_listing_everything_missing(importer: TestClient, import_root: Path) -> None:
    demos = import_root / "demos"
    info = json.loads((demos / layout.INFO_PATH).read_text())
    del info["features"]["observation.contacts"]
    del info["features"]["observation.images.left"]
    (demos / layout.INFO_PATH).write_text(json.dumps(info))
    (demos / layout.STATS_PATH).unlink()
    text = messages(post(importer, "local:demos"))
    assert "'observation.contacts' is missing" in text
    assert "no image feature" in text and "observation.images.<camera>" in text
    assert "meta/stats.json is missing" in text

    shutil.rmtree(demos / "data")
    (demos / layout.INFO_PATH).write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    text = messages(post(importer, "local:demos"))
    assert "v2.1" in text and "no data files" in text
    assert messages(post(importer, "local:nowhere")).endswith("no such folder under the import root")


def test_sources_outside_the_import_root_are_refused(importer: TestClient, import_root: Path, tmp_path: Path) -> None:
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    assert "leaves the import root" in messages(post(importer, "local:../elsewhere"))
    assert "relative to the import root" in messages(post(importer, "local:/etc"))
    (import_root / "link").symlink_to(outside, target_is_directory=True)
    assert "leaves the import root" in messages(post(importer, "local:link"))
    (import_root / "demos" / "meta" / "secret.json").symlink_to(outside / "secret.json")
    (outside / "secret.json").write_text("{}")
    assert "links out of the import root" in messages(post(importer, "local:demos"))


def test_without_an_import_root_local_imports_are_off(client: TestClient) -> None:
    assert "DEXFACTORY_IMPORT_ROOT" in messages(post(client, "local:demos"))


def test_an_s3_source_is_read_with_the_servers_credentials(
    settings: Settings, s3_store: S3Store, generated: Path
) -> None:
    from services.api.main import create_app

    incoming = S3Store(s3_store.settings.model_copy(update={"prefix": "incoming"}))  # beside the factory's prefix
    for path in generated.rglob("*"):
        if path.is_file() and path.name != layout.MANIFEST_PATH:
            incoming.put_file(f"demos/{path.relative_to(generated).as_posix()}", path)
    limited = settings.model_copy(update={"import_max_files": 3})
    source = f"s3://{s3_store.settings.bucket}/incoming/demos"
    with TestClient(create_app(limited)) as small:
        assert "import_max_files" in messages(post(small, source))
    with TestClient(create_app(settings)) as client:
        response = post(client, source, "from-s3")
        assert response.status_code == 201, response.text
        assert response.json()["counts"]["episodes"] == 3
