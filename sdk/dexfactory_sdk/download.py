"""Dataset download: every file of ``GET /datasets/{id}/files`` into a folder, in parallel over one
connection pool, each checked against the manifest's SHA-256 before it gets its real name.

- **Resume**: a file already there with the right size and hash is kept; a partial one (``.<name>.part``
  beside it) is continued with ``Range`` when the server answers 206, else downloaded again from the start.
  A resumed file whose hash does not match is downloaded once more from scratch before giving up.
- **Fresh URLs**: presigned URLs expire; a 403 (or a listing about to expire) makes the downloader list the
  files again (one listing for all the threads that saw it) and go on with the new URLs.
- **Confined**: a path the server names outside the folder (absolute, ``..``, a drive, a backslash, or
  through a symlink) is refused with ``ValueError`` before anything is written.
- The manifest (``manifest.json``, which has no hash of its own) is written last, so a folder with a
  manifest is a complete download.
"""

from __future__ import annotations

import hashlib
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath, PureWindowsPath

import httpx

from dexfactory_sdk._base import Retry
from dexfactory_sdk.errors import ChecksumMismatchError, DownloadError, retry_after_s
from dexfactory_sdk.models import DatasetFile, DatasetFiles
from dexfactory_sdk.progress import ProgressBar

MANIFEST = "manifest.json"
#: A listing whose URLs expire sooner than this is renewed before the next file starts.
EXPIRY_MARGIN_S = 30.0
MAX_REFRESHES = 5


def _umask() -> int:
    """The process's umask, read once at import: ``os.umask`` reads it only by setting it (0077 in between)."""
    umask = os.umask(0o077)
    os.umask(umask)
    return umask


#: The mode of downloaded files: what ``open`` would give a new file.
FILE_MODE = 0o666 & ~_umask()


def inside(root: Path, relative: str) -> Path:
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


def sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


@dataclass
class DownloadReport:
    """What a download did: files fetched (whole or resumed), kept as they were, and URL refreshes."""

    root: Path
    downloaded: list[str]
    resumed: list[str]
    skipped: list[str]
    refreshes: int


class _ExpiredError(Exception):
    pass


class _RestartError(Exception):
    pass


class _BusyError(Exception):
    """The storage answered 429 or 5xx: worth another try."""

    def __init__(self, status: int, retry_after: float | None) -> None:
        self.retry_after = retry_after
        super().__init__(f"storage answered {status}")


class Downloader:
    def __init__(
        self,
        http: httpx.Client,
        list_files: Callable[[], DatasetFiles],
        root: Path,
        *,
        workers: int = 8,
        retry: Retry | None = None,
        progress: bool = False,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.http, self.list_files, self.root = http, list_files, Path(root)
        self.workers, self.retry, self.sleep = max(1, workers), retry or Retry(), sleep
        self._lock = threading.Lock()
        self._listing = self._checked(list_files())
        self._generation = 0
        self.refreshes = 0
        self.downloaded: list[str] = []
        self.resumed: list[str] = []
        self.skipped: list[str] = []
        total = sum(f.size for f in self._listing.files)
        self._bytes_total, self._bytes_done = total, 0
        self._bar = ProgressBar(f"dataset {self._listing.dataset_id}") if progress else None

    def _checked(self, listing: DatasetFiles) -> DatasetFiles:
        for file in listing.files:  # every path before any byte is written
            inside(self.root, file.path)
        return listing

    def _current(self, path: str) -> tuple[DatasetFile, int]:
        with self._lock:
            expires = self._listing.expires_at
            if expires.tzinfo is None:
                expires = expires.replace(tzinfo=UTC)
            generation = self._generation
        if (expires - datetime.now(UTC)).total_seconds() < EXPIRY_MARGIN_S:
            self._refresh(generation)
        with self._lock:
            for file in self._listing.files:
                if file.path == path:
                    return file, self._generation
        raise DownloadError(f"{path}: no longer listed by the server")

    def _refresh(self, seen: int) -> None:
        """List the files again, unless another thread already did since generation ``seen``."""
        with self._lock:
            if self._generation != seen:
                return
            if self.refreshes >= MAX_REFRESHES:
                raise DownloadError(f"download URLs still refused after {MAX_REFRESHES} fresh listings")
            self._listing = self._checked(self.list_files())
            self._generation += 1
            self.refreshes += 1

    def run(self) -> DownloadReport:
        files = [f.path for f in self._listing.files if f.path != MANIFEST]
        with ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="dexfactory-download") as pool:
            futures = [pool.submit(self._file, path) for path in files]
            try:
                for future in as_completed(futures):
                    future.result()
            except BaseException:
                for future in futures:
                    future.cancel()
                raise
        if any(f.path == MANIFEST for f in self._listing.files):
            self._file(MANIFEST)
        if self._bar is not None:
            self._bar.close(1.0, self._status())
        return DownloadReport(self.root, self.downloaded, self.resumed, self.skipped, self.refreshes)

    def _status(self) -> str:
        done = len(self.downloaded) + len(self.skipped)
        return (
            f"{done}/{len(self._listing.files)} files · {self._bytes_done / 1e6:.1f}/{self._bytes_total / 1e6:.1f} MB"
        )

    def _advance(self, n: int) -> None:
        with self._lock:
            self._bytes_done += n
            if self._bar is not None:
                fraction = self._bytes_done / self._bytes_total if self._bytes_total else None
                self._bar.update(fraction, self._status())

    def _file(self, path: str) -> None:
        file, generation = self._current(path)
        dest = inside(self.root, path)
        if file.sha256 and dest.is_file() and dest.stat().st_size == file.size and sha256(dest) == file.sha256:
            with self._lock:
                self.skipped.append(path)
            self._advance(file.size)
            return
        dest.parent.mkdir(parents=True, exist_ok=True)
        part = dest.with_name(f".{dest.name}.part")
        failures = 0
        restarted = False
        resumed_any = False
        while True:
            try:
                resumed = self._fetch(file, part)
                resumed_any |= resumed
            except _ExpiredError:
                self._refresh(generation)
                file, generation = self._current(path)
                continue
            except _RestartError:
                part.unlink(missing_ok=True)
                continue
            except (httpx.TransportError, _BusyError) as exc:
                failures += 1
                if failures >= self.retry.attempts:
                    raise DownloadError(f"{path}: {exc} ({failures} tries)") from exc
                self.sleep(self.retry.delay(failures - 1, exc.retry_after if isinstance(exc, _BusyError) else None))
                continue
            size = part.stat().st_size
            if size == file.size and (not file.sha256 or sha256(part) == file.sha256):
                os.replace(part, dest)
                with self._lock:
                    self.downloaded.append(path)
                    if resumed_any:
                        self.resumed.append(path)
                return
            part.unlink(missing_ok=True)
            if resumed_any and not restarted:  # the kept part may be what was wrong: once more, whole
                restarted, resumed_any = True, False
                continue
            raise ChecksumMismatchError(
                f"{path}: downloaded bytes do not match the manifest's SHA-256 and size ({size} of {file.size} bytes)"
            )

    def _fetch(self, file: DatasetFile, part: Path) -> bool:
        """Bring ``part`` to the file's full length; True when it continued bytes already there."""
        have = part.stat().st_size if part.exists() else 0
        if have > file.size:
            part.unlink()
            have = 0
        if have and have == file.size:
            return True
        headers = {"Range": f"bytes={have}-"} if have else {}
        with self.http.stream("GET", file.url, headers=headers) as response:
            if response.status_code == 403:
                raise _ExpiredError()
            if response.status_code == 416:
                raise _RestartError()
            if response.status_code >= 500 or response.status_code == 429:
                raise _BusyError(response.status_code, retry_after_s(response))
            if response.status_code not in (200, 206):
                raise DownloadError(f"{file.path}: storage answered {response.status_code}: {response.read()[:200]!r}")
            append = response.status_code == 206 and have > 0 and _range_start(response) == have
            if response.status_code == 206 and not append:
                raise _RestartError()
            flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC)
            fd = os.open(part, flags, 0o666)  # the umask applies, as for any new file
            with os.fdopen(fd, "wb") as out:
                for chunk in response.iter_bytes():  # as received: a dropped connection keeps what came
                    out.write(chunk)
                    self._advance(len(chunk))
        return append


def _range_start(response: httpx.Response) -> int | None:
    value = response.headers.get("Content-Range", "")  # "bytes 100-199/200"
    try:
        return int(value.split()[1].split("-")[0])
    except (IndexError, ValueError):
        return None
