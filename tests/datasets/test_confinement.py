"""Paths a dataset names stay inside their folder: the reader's cache (``dexfactory.datasets.open`` of an
s3:// URI and BC's ``open_store_dataset``) refuses manifest keys that would write outside it, as the SDK's
download does; an import refuses source keys that would land outside the tenant's dataset prefix; API ids
are patterns that cannot hold a path."""

from pathlib import Path

import pytest
from dexfactory.datasets.importer import DatasetImportError, ImportLimits, _listing
from dexfactory.datasets.reader import DatasetError, confined
from dexfactory.datasets.spec import DATASET_ID, DatasetTarget
from dexfactory.storage import S3Store
from pydantic import ValidationError

ESCAPES = ["../evil", "a/../../evil", "/etc/passwd", "a//b", "./a", "a/./b", "a\\..\\b", "", "a/..", "~/x"]


@pytest.mark.parametrize("key", ESCAPES)
def test_confined_refuses_keys_that_leave_the_folder(tmp_path: Path, key: str) -> None:
    with pytest.raises(DatasetError, match="refusing the path"):
        confined(tmp_path, key)


def test_confined_refuses_a_symlink_out_and_keeps_plain_keys(tmp_path: Path) -> None:
    root, outside = tmp_path / "root", tmp_path / "outside"
    root.mkdir()
    outside.mkdir()
    (root / "link").symlink_to(outside, target_is_directory=True)
    with pytest.raises(DatasetError, match="leads outside"):
        confined(root, "link/file.parquet")
    assert confined(root, "data/chunk-000/file-000.parquet") == root / "data/chunk-000/file-000.parquet"


def _hostile_manifest(s3_store: S3Store, prefix: str, key: str) -> None:
    s3_store.put_bytes(f"{prefix}/data/x.parquet", b"x")
    files = {key: {"sha256": "0" * 64, "size": 1}}
    s3_store.put_json(f"{prefix}/manifest.json", {"files": files})


@pytest.mark.parametrize("key", ["../../../../escaped.parquet", "/tmp/escaped.parquet"])
def test_opening_an_s3_dataset_refuses_a_manifest_key_out_of_the_cache(
    s3_store: S3Store, s3_endpoint: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, key: str
) -> None:
    import dexfactory.datasets as d

    cache = tmp_path / "cache"
    monkeypatch.setenv("DEXFACTORY_CACHE", str(cache))
    for name, value in {
        "DEXFACTORY_S3_ENDPOINT": s3_endpoint, "AWS_ACCESS_KEY_ID": s3_store.settings.access_key,
        "AWS_SECRET_ACCESS_KEY": s3_store.settings.secret_key, "DEXFACTORY_S3_ACCESS_KEY": s3_store.settings.access_key,
        "DEXFACTORY_S3_SECRET_KEY": s3_store.settings.secret_key,
    }.items():  # fmt: skip
        monkeypatch.setenv(name, value)
    _hostile_manifest(s3_store, "datasets/t/hostile", key)
    uri = f"s3://{s3_store.settings.bucket}/{s3_store.settings.prefix}/datasets/t/hostile"
    with pytest.raises(DatasetError, match="refusing the path"):
        d.open(uri)
    assert not (tmp_path / "escaped.parquet").exists()
    assert not Path("/tmp/escaped.parquet").exists()
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert all(p.is_relative_to(cache) for p in written)


def test_bc_refuses_a_manifest_key_out_of_its_cache(
    s3_store: S3Store, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dexfactory.bc.data import BCDataError, open_store_dataset

    monkeypatch.setenv("DEXFACTORY_CACHE", str(tmp_path / "cache"))
    _hostile_manifest(s3_store, "datasets/t/hostile", "../../../../../escaped.parquet")
    with pytest.raises(BCDataError, match="refusing the path"):
        open_store_dataset(s3_store, "t/hostile")
    assert not any(p.is_file() for p in tmp_path.rglob("*"))


class _Listing:
    """A source store that lists what it is given (an S3 listing can hold any key)."""

    def __init__(self, keys: list[str]) -> None:
        self.keys = keys

    def list(self, prefix: str) -> list[str]:
        return self.keys

    def size(self, key: str) -> int:
        return 1


@pytest.mark.parametrize("key", ["data/../../other-tenant/x.parquet", "meta/./info.json", "data//x.parquet"])
def test_an_import_refuses_source_keys_that_would_leave_the_dataset(key: str) -> None:
    with pytest.raises(DatasetImportError) as err:
        _listing(_Listing(["meta/info.json", key]), ImportLimits(100, 10**6))  # type: ignore[arg-type]
    assert "not a plain relative object key" in err.value.problems[0]


@pytest.mark.parametrize("dataset_id", ["..", "../x", "a/b", "a\\b", ".hidden", "A", "x" * 64, "%2e%2e"])
def test_dataset_ids_cannot_hold_a_path(dataset_id: str) -> None:
    import re

    assert not re.match(DATASET_ID, dataset_id)
    with pytest.raises(ValidationError):
        DatasetTarget(id=dataset_id)
