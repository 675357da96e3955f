"""The same storage tests on the local backend and on a real S3 server (SeaweedFS)."""

import hashlib
from pathlib import Path

import httpx
import pytest
from dexfactory.storage import LocalStore, ObjectStore, S3Store, open_store
from dexfactory.storage.base import ObjectNotFoundError

from tests.conftest import S3Server


@pytest.fixture(params=["local", "s3"])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> ObjectStore:
    if request.param == "local":
        return LocalStore(tmp_path / "store")
    s3: ObjectStore = request.getfixturevalue("s3_store")
    return s3


def test_round_trip_list_copy_delete(store: ObjectStore, tmp_path: Path) -> None:
    store.put_bytes("a/b/one.bin", b"\x00\x01payload")
    src = tmp_path / "two.txt"
    src.write_text("two")
    store.put_file("a/two.txt", src)
    store.put_json("a/c/three.json", {"x": [1, 2]})
    assert store.get_bytes("a/b/one.bin") == b"\x00\x01payload"
    assert store.get_json("a/c/three.json") == {"x": [1, 2]}
    assert store.get_file("a/two.txt", tmp_path / "out" / "two.txt").read_text() == "two"
    assert list(store.list("a/")) == ["a/b/one.bin", "a/c/three.json", "a/two.txt"]
    assert store.size("a/b/one.bin") == 9 and store.exists("a/two.txt")
    store.copy("a/two.txt", "z/copy.txt")
    assert store.get_bytes("z/copy.txt") == b"two"
    store.delete("a/two.txt")
    assert not store.exists("a/two.txt")
    assert store.delete_prefix("a/") == 2 and list(store.list("a/")) == []


def test_listing_after_a_key_skips_what_sorts_before_it(store: ObjectStore) -> None:
    for key in ("jobs/job-01/job.json", "jobs/job-02/job.json", "jobs/job-02/shards/0/shard.json",
                "jobs/job-03/job.json", "other/x.json"):  # fmt: skip
        store.put_json(key, {})
    assert list(store.list("jobs/", start_after="jobs/job-02")) == [
        "jobs/job-02/job.json", "jobs/job-02/shards/0/shard.json", "jobs/job-03/job.json",
    ]  # fmt: skip
    assert list(store.list("jobs/", start_after="jobs/job-02/job.json")) == [
        "jobs/job-02/shards/0/shard.json", "jobs/job-03/job.json",
    ]  # fmt: skip
    assert list(store.list("jobs/", start_after="jobs/job-1")) == []
    assert list(store.list("", start_after="jobs/job-03/job.json")) == ["other/x.json"]


def test_missing_and_invalid_keys(store: ObjectStore) -> None:
    with pytest.raises(ObjectNotFoundError, match="no object 'nope/x'"):
        store.get_bytes("nope/x")
    for bad in ("../escape", "/abs", "a//b", "sp ace", "a/.tmp-x1"):
        with pytest.raises(ValueError, match="invalid object key"):
            store.put_bytes(bad, b"")
    with pytest.raises(ObjectNotFoundError, match="no object 'nope/src'"):
        store.copy("nope/src", "dest/x")
    assert not store.exists("dest/x")


def test_local_listing_stays_inside_the_store(tmp_path: Path) -> None:
    (tmp_path / "outside.json").write_text("{}")
    store = LocalStore(tmp_path / "store")
    store.put_json("a/inside.json", {})
    with pytest.raises(ValueError, match=r"invalid object key '\.\.'"):
        list(store.list("../"))
    with pytest.raises(ValueError, match="invalid object key"):
        list(store.list("a/../../out"))
    assert list(store.list("a/in")) == ["a/inside.json"]


def test_presigned_get_returns_the_bytes(store: ObjectStore) -> None:
    store.put_bytes("shared/file.bin", b"presigned!")
    url = store.presign_get("shared/file.bin")
    if url.startswith("file://"):
        assert Path(url[7:]).read_bytes() == b"presigned!"
    else:
        assert httpx.get(url).content == b"presigned!"
    with pytest.raises(ObjectNotFoundError):
        store.presign_get("shared/missing.bin")


def test_large_objects_go_up_in_parts(store: ObjectStore, tmp_path: Path) -> None:
    big = tmp_path / "big.bin"
    data = bytes(range(256)) * (20 * 1024 * 1024 // 256)  # 20 MiB > the 16 MiB part size
    big.write_bytes(data)
    store.put_file("big/blob.bin", big)
    back = store.get_file("big/blob.bin", tmp_path / "back.bin").read_bytes()
    assert hashlib.sha256(back).digest() == hashlib.sha256(data).digest()


def test_presigned_urls_are_signed_for_the_public_endpoint(s3_server: S3Server) -> None:
    port = s3_server.endpoint.rsplit(":", 1)[1]
    public = f"localhost:{port}"  # what a browser would use; the services talk to 127.0.0.1
    store = S3Store(s3_server.settings("public-url", public_endpoint=public))
    store.put_bytes("k.txt", b"via public")
    url = store.presign_get("k.txt")
    assert url.startswith(f"http://{public}/public-url/k.txt?")
    assert "X-Amz-Signature=" in url
    assert httpx.get(url).content == b"via public"


def test_local_writes_are_atomic(tmp_path: Path) -> None:
    store = LocalStore(tmp_path)
    store.put_bytes("x/obj", b"old")

    class SimulatedCrashError(Exception):
        pass

    def failing_write(f: object) -> None:
        f.write(b"half")  # type: ignore[attr-defined]
        raise SimulatedCrashError

    with pytest.raises(SimulatedCrashError):
        store._atomic_write("x/obj", failing_write)
    assert store.get_bytes("x/obj") == b"old"  # the old object, whole
    assert list(store.list("")) == ["x/obj"]  # no temporary file is visible
    assert [p.name for p in (tmp_path / "x").iterdir()] == ["obj"]


def test_open_store_uris(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, s3_server: S3Server) -> None:
    assert isinstance(open_store(tmp_path / "s"), LocalStore)
    assert isinstance(open_store((tmp_path / "f").as_uri()), LocalStore)
    with pytest.raises(ValueError, match="unsupported scheme 'gs'"):
        open_store("gs://bucket/x")
    monkeypatch.delenv("DEXFACTORY_S3_ENDPOINT", raising=False)
    with pytest.raises(ValueError, match="DEXFACTORY_S3_ENDPOINT"):
        open_store("s3://bucket/prefix")
    for name, value in s3_server.env().items():
        monkeypatch.setenv(name, value)
    s3 = open_store("s3://uri-bucket/some/prefix")
    assert isinstance(s3, S3Store) and s3.uri == "s3://uri-bucket/some/prefix"
