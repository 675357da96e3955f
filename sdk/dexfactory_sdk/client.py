"""The client. Responses are the API's JSON as dicts (the OpenAPI document, ``openapi/openapi.json``,
describes every field)."""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import httpx

from dexfactory_sdk.errors import JobFailedError, raise_for_response

JSON = dict[str, Any]
TERMINAL = {"succeeded", "failed", "cancelled"}


def _umask() -> int:
    """The process's umask, read once at import: ``os.umask`` reads it only by setting it (0077 in between)."""
    umask = os.umask(0o077)
    os.umask(umask)
    return umask


#: The mode of downloaded files: what ``open`` would give a new file (the temporary files are 0600).
FILE_MODE = 0o666 & ~_umask()


class Client:
    """:param base_url: the API, e.g. ``http://127.0.0.1:8000``.
    :param api_key: a Bearer API key (``make up`` writes a development key to ``.dexfactory/dev-api-key``).
    """

    def __init__(self, base_url: str, api_key: str, *, timeout_s: float = 30.0, http: httpx.Client | None = None):
        self._http = http or httpx.Client(base_url=base_url, timeout=timeout_s)
        self._auth = {"Authorization": f"Bearer {api_key}"}

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _request(self, method: str, path: str, **kwargs: Any) -> JSON:
        headers = {**self._auth, **kwargs.pop("headers", {})}
        response = self._http.request(method, path, headers=headers, **kwargs)
        raise_for_response(response)
        result: JSON = response.json()
        return result

    # Jobs
    def create_job(self, spec: JSON | Any, *, idempotency_key: str | None = None) -> JSON:
        """Queue a generation job; ``spec`` is a dict or a ``GenerationSpec``. With ``idempotency_key``,
        retrying the same request returns the same job instead of a second one."""
        body = spec.model_dump(mode="json") if hasattr(spec, "model_dump") else spec
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        return self._request("POST", "/jobs", json=body, headers=headers)

    def get_job(self, job_id: str) -> JSON:
        return self._request("GET", f"/jobs/{job_id}")

    def list_jobs(self, *, state: str | None = None, page_size: int = 20) -> Iterator[JSON]:
        """Every job of the tenant, newest first (pages are fetched as needed)."""
        params: dict[str, Any] = {"limit": page_size, **({"state": state} if state else {})}
        yield from self._pages("/jobs", params)

    def cancel_job(self, job_id: str) -> JSON:
        return self._request("POST", f"/jobs/{job_id}/cancel")

    def wait_for_job(
        self,
        job_id: str,
        *,
        timeout_s: float | None = None,
        poll_s: float = 1.0,
        on_progress: Callable[[JSON], None] | None = None,
    ) -> JSON:
        """Poll until the job ends; returns it when it succeeded, raises ``JobFailedError`` otherwise
        and ``TimeoutError`` after ``timeout_s``. ``on_progress`` gets the job after each poll."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            job = self.get_job(job_id)
            if on_progress is not None:
                on_progress(job)
            if job["state"] in TERMINAL:
                if job["state"] != "succeeded":
                    raise JobFailedError(job)
                return job
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} is still {job['state']} after {timeout_s} s")
            time.sleep(poll_s)

    # Datasets
    def list_datasets(self, *, page_size: int = 20) -> Iterator[JSON]:
        yield from self._pages("/datasets", {"limit": page_size})

    def get_dataset(self, dataset_id: str) -> JSON:
        """The dataset's manifest."""
        return self._request("GET", f"/datasets/{dataset_id}")

    def dataset_files(self, dataset_id: str) -> list[JSON]:
        """Each file's path, size, SHA-256 and a presigned URL."""
        files: list[JSON] = self._request("GET", f"/datasets/{dataset_id}/files")["files"]
        return files

    def download_dataset(self, dataset_id: str, target: str | Path) -> Path:
        """Download every file into ``target`` (LeRobot v3.0 layout), checking each SHA-256; files already
        there with the right hash are kept. ``dexfactory.datasets.open(target)`` reads the result.

        Each file is written under a temporary name and renamed into place once complete and checked, so an
        interrupted or corrupt download never leaves a partial file under its real name. A path the server
        names outside ``target`` (absolute, or with ``..``) is refused with ``ValueError``."""
        root = Path(target)
        for file in self.dataset_files(dataset_id):
            path = _inside(root, file["path"])
            if file["sha256"] and path.is_file() and _sha256(path) == file["sha256"]:
                continue
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
            part = Path(name)
            try:
                os.fchmod(fd, FILE_MODE)
                with (
                    os.fdopen(fd, "wb") as out,
                    httpx.stream("GET", file["url"], timeout=self._http.timeout) as response,
                ):
                    response.raise_for_status()
                    for chunk in response.iter_bytes():
                        out.write(chunk)
                if file["sha256"] and _sha256(part) != file["sha256"]:
                    raise OSError(f"{file['path']}: downloaded bytes do not match the manifest's SHA-256")
                os.replace(part, path)
            finally:
                part.unlink(missing_ok=True)
        return root

    # Policies
    def create_policy(self, spec: JSON | Any) -> JSON:
        body = spec.model_dump(mode="json") if hasattr(spec, "model_dump") else spec
        return self._request("POST", "/policies", json=body)

    def get_policy(self, policy_id: str) -> JSON:
        return self._request("GET", f"/policies/{policy_id}")

    def list_policies(self, *, page_size: int = 20) -> Iterator[JSON]:
        yield from self._pages("/policies", {"limit": page_size})

    def _pages(self, path: str, params: dict[str, Any]) -> Iterator[JSON]:
        cursor = None
        while True:
            page = self._request("GET", path, params={**params, **({"cursor": cursor} if cursor else {})})
            yield from page["items"]
            cursor = page.get("next_cursor")
            if not cursor:
                return


def _inside(root: Path, relative: str) -> Path:
    """``root / relative`` for a server-given relative POSIX path that stays inside ``root``."""
    parts = PurePosixPath(relative).parts
    if (
        not parts
        or PurePosixPath(relative).is_absolute()
        or PureWindowsPath(relative).drive
        or "\\" in relative
        or any(part in {"..", "."} for part in parts)
    ):
        raise ValueError(f"refusing dataset file path {relative!r}: not a relative path inside the dataset")
    path = root.joinpath(*parts)
    if not path.resolve().is_relative_to(root.resolve()):  # e.g. through a symlink already in target
        raise ValueError(f"refusing dataset file path {relative!r}: it leads outside {root}")
    return path


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()
