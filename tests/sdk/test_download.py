"""Dataset download against a real local HTTP server that plays the API's file listing and the object
store's presigned URLs: resume (Range, or from scratch where the server ignores Range), files already
complete kept, SHA-256 mismatches refused, expired URLs replaced by a fresh listing, all over one pool."""

import hashlib
import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from dexfactory_sdk import ChecksumMismatchError, Client, NotSupportedError, Retry

FILES = {f"data/chunk-000/file-{i:03d}.parquet": bytes([i]) * (50_000 + i) for i in range(6)}
FILES["meta/info.json"] = b'{"codebase_version": "v3.0"}'


@dataclass
class Store:
    files: dict[str, bytes]
    ranges: bool = True
    token: int = 0  # URLs of older listings answer 403 (expired)
    wrong_sha: set[str] = field(default_factory=set)
    cut: dict[str, int] = field(default_factory=dict)  # path -> bytes sent before the connection drops (once)
    gets: list[tuple[str, str | None]] = field(default_factory=list)
    listings: int = 0
    local_store: bool = False


def make_handler(store: Store) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, format: str, *args: object) -> None:
            pass

        def send(self, code: int, body: bytes, headers: dict[str, str] | None = None) -> None:
            self.send_response(code)
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:
            host = f"http://127.0.0.1:{self.server.server_address[1]}"
            if self.path == "/datasets/grasps/files":
                if store.local_store:
                    return self.send(501, b'{"detail": "this server keeps its datasets in a local folder"}')
                store.listings += 1
                store.token += 1
                files = [{"path": p, "size": len(d), "url": f"{host}/blob/{p}?token={store.token}",
                          "sha256": hashlib.sha256(b"else" if p in store.wrong_sha else d).hexdigest()}
                         for p, d in store.files.items()]  # fmt: skip
                files.append({"path": "manifest.json", "size": 2, "url": f"{host}/blob/manifest.json?token=0"})
                expires = (datetime.now(UTC) + timedelta(hours=1)).isoformat()
                listing = {"dataset_id": "grasps", "expires_at": expires, "files": files}
                return self.send(200, json.dumps(listing).encode())
            path, _, query = self.path.removeprefix("/blob/").partition("?token=")
            store.gets.append((path, self.headers.get("Range")))
            if path == "manifest.json":
                return self.send(200, b"{}")
            if int(query) != store.token:
                return self.send(403, b"<Error><Code>AccessDenied</Code><Message>Request has expired</Message></Error>")
            data = store.files[path]
            start = 0
            if store.ranges and self.headers.get("Range"):
                start = int(self.headers["Range"].removeprefix("bytes=").rstrip("-"))
                self.send_response(206)
                self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
            else:
                self.send_response(200)
            self.send_header("Content-Length", str(len(data) - start))
            self.end_headers()
            if path in store.cut:
                self.wfile.write(data[start : start + store.cut.pop(path)])
                self.wfile.flush()
                self.close_connection = True
                self.connection.close()
                return
            self.wfile.write(data[start:])

    return Handler


@pytest.fixture
def store() -> Iterator[Store]:
    s = Store(dict(FILES))
    server = ThreadingHTTPServer(("127.0.0.1", 0), make_handler(s))
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    s.url = f"http://127.0.0.1:{server.server_port}"  # type: ignore[attr-defined]
    yield s
    server.shutdown()
    server.server_close()


def client(store: Store) -> Client:
    c = Client(store.url, "key", retry=Retry(attempts=4, backoff_s=0.01))  # type: ignore[attr-defined]
    return c


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_a_download_is_complete_and_checked(store: Store, tmp_path: Path) -> None:
    with client(store) as sdk:
        report = sdk.download_dataset_report("grasps", tmp_path / "out", workers=4)
    assert tree(tmp_path / "out") == {**FILES, "manifest.json": b"{}"}
    assert sorted(report.downloaded) == sorted([*FILES, "manifest.json"]) and report.skipped == []


def test_complete_files_are_kept_and_partial_ones_continued_with_range(store: Store, tmp_path: Path) -> None:
    out = tmp_path / "out"
    kept, partial = "data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet"
    (out / "data/chunk-000").mkdir(parents=True)
    (out / kept).write_bytes(FILES[kept])
    (out / f"data/chunk-000/.{Path(partial).name}.part").write_bytes(FILES[partial][:20_000])
    with client(store) as sdk:
        report = sdk.download_dataset_report("grasps", out)
    assert tree(out) == {**FILES, "manifest.json": b"{}"}
    assert kept in report.skipped and report.resumed == [partial]
    assert (partial, "bytes=20000-") in store.gets and not [g for g in store.gets if g[0] == kept]


def test_a_dropped_connection_resumes_where_it_stopped(store: Store, tmp_path: Path) -> None:
    dropped = "data/chunk-000/file-002.parquet"
    store.cut[dropped] = 30_000
    with client(store) as sdk:
        sdk.download_dataset("grasps", tmp_path / "out")
    assert tree(tmp_path / "out")[dropped] == FILES[dropped]
    tries = [r for p, r in store.gets if p == dropped]
    assert tries[0] is None and tries[1] is not None and tries[1].startswith("bytes=")


def test_without_range_support_a_partial_file_is_downloaded_again(store: Store, tmp_path: Path) -> None:
    store.ranges = False
    out = tmp_path / "out"
    partial = "data/chunk-000/file-003.parquet"
    (out / "data/chunk-000").mkdir(parents=True)
    (out / f"data/chunk-000/.{Path(partial).name}.part").write_bytes(b"x" * 10_000)  # garbage, too
    with client(store) as sdk:
        sdk.download_dataset("grasps", out)
    assert tree(out) == {**FILES, "manifest.json": b"{}"}


def test_a_sha_mismatch_leaves_nothing_under_the_name(store: Store, tmp_path: Path) -> None:
    bad = "data/chunk-000/file-004.parquet"
    store.wrong_sha.add(bad)
    with client(store) as sdk, pytest.raises(ChecksumMismatchError, match="do not match"):
        sdk.download_dataset("grasps", tmp_path / "out")
    left = tree(tmp_path / "out")
    assert bad not in left and not [p for p in left if p.endswith(".part")] and "manifest.json" not in left


def test_a_resumed_file_that_does_not_match_is_fetched_whole_once_more(store: Store, tmp_path: Path) -> None:
    out = tmp_path / "out"
    path = "data/chunk-000/file-005.parquet"
    (out / "data/chunk-000").mkdir(parents=True)
    (out / f"data/chunk-000/.{Path(path).name}.part").write_bytes(b"\xff" * 1000)  # wrong first bytes
    with client(store) as sdk:
        sdk.download_dataset("grasps", out)
    assert tree(out)[path] == FILES[path]
    assert [r for p, r in store.gets if p == path] == ["bytes=1000-", None]


def test_expired_urls_are_replaced_by_a_fresh_listing(store: Store, tmp_path: Path) -> None:
    with client(store) as sdk:
        listing = sdk.dataset_files("grasps")
        original = sdk.dataset_files
        calls = iter([listing])  # the download's first listing is the one fetched above: its URLs expire now
        sdk.dataset_files = lambda dataset_id, **kw: next(calls, None) or original(dataset_id)  # type: ignore[method-assign]
        store.token += 1
        report = sdk.download_dataset_report("grasps", tmp_path / "out", workers=3)
    assert tree(tmp_path / "out") == {**FILES, "manifest.json": b"{}"}
    assert report.refreshes == 1 and store.listings == 2  # threads that saw a 403 shared one fresh listing


def test_a_local_store_server_says_so(store: Store, tmp_path: Path) -> None:
    store.local_store = True
    with client(store) as sdk, pytest.raises(NotSupportedError, match="local folder"):
        sdk.download_dataset("grasps", tmp_path / "out")
