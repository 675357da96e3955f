"""Files land with the mode a new file gets (0666 less the umask), not the 0600 of the temporary files they
are written as: teammates on a shared disk read each other's datasets."""

import functools
import hashlib
import os
import subprocess
import sys
import tempfile
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest
from dexfactory.storage import LocalStore
from dexfactory_sdk import Client

REPO_ROOT = Path(__file__).resolve().parents[2]
PAYLOAD = b"parquet bytes"


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:
        pass


def write_files(folder: str) -> None:
    """Store, fetch and download one file each under ``folder``; run in a fresh process with the umask set
    before anything is imported (the modules read it once)."""
    root = Path(folder)
    store = LocalStore(root / "store")
    store.put_bytes("datasets/d/data.parquet", PAYLOAD)
    fd, name = tempfile.mkstemp(dir=root)  # fetched into a private temporary file, as the checkpoint cache does
    os.close(fd)
    store.get_file("datasets/d/data.parquet", Path(name)).rename(root / "fetched.parquet")

    handler = functools.partial(_QuietHandler, directory=str(store.root))
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_port}/datasets/d/data.parquet"
    listing = {"dataset_id": "d", "expires_at": "2030-01-01T00:00:00Z",
               "files": [{"path": "data.parquet", "size": len(PAYLOAD), "url": url,
                          "sha256": hashlib.sha256(PAYLOAD).hexdigest()}]}  # fmt: skip
    api = httpx.Client(
        base_url="http://api", transport=httpx.MockTransport(lambda _: httpx.Response(200, json=listing))
    )
    try:
        Client("http://api", "key", http=api).download_dataset("d", root / "downloaded")
    finally:
        server.shutdown()


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o027, 0o640)])
def test_stored_fetched_and_downloaded_files_honour_the_umask(tmp_path: Path, umask: int, mode: int) -> None:
    code = f"import os; os.umask({umask}); import tests.datasets.test_file_modes as t; t.write_files({str(tmp_path)!r})"
    subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, check=True, timeout=60)
    files = [
        tmp_path / "store/datasets/d/data.parquet",
        tmp_path / "fetched.parquet",
        tmp_path / "downloaded/data.parquet",
    ]
    assert {str(f): oct(f.stat().st_mode & 0o777) for f in files} == {str(f): oct(mode) for f in files}
