"""The object-store interface every service writes through.

Keys are '/'-separated relative paths ("datasets/demo/meta/info.json"), the same in every backend. A put
is atomic: a reader sees the old object or the whole new one, never part of it. Callers build crash-safe
multi-object writes on top by writing a marker object last (a shard's record, a dataset's manifest).
"""

from __future__ import annotations

import hashlib
import re
from abc import ABC, abstractmethod
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

#: Names starting this are temporary files of a write in progress, never keys.
TMP_PREFIX = ".tmp-"
_KEY = re.compile(r"^[A-Za-z0-9._\-=]+(/[A-Za-z0-9._\-=]+)*$")


class StorageError(RuntimeError):
    """The store could not be reached or refused an operation."""


class ObjectNotFoundError(StorageError, KeyError):
    """No object under that key."""


def check_key(key: str) -> str:
    if not _KEY.match(key) or any(part in {".", ".."} for part in key.split("/")):
        raise ValueError(f"invalid object key {key!r}: use '/'-separated names of letters, digits, '.', '_', '-', '='")
    if any(part.startswith(TMP_PREFIX) for part in key.split("/")):
        raise ValueError(
            f"invalid object key {key!r}: names starting {TMP_PREFIX!r} are the stores' own temporary files"
        )
    return key


def sha256_file(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


class ObjectStore(ABC):
    """Put, get, list and sign objects by key."""

    #: A URI naming this store, e.g. "file:///data" or "s3://bucket/prefix".
    uri: str

    @abstractmethod
    def put_bytes(self, key: str, data: bytes, content_type: str = "application/octet-stream") -> None: ...

    @abstractmethod
    def put_file(self, key: str, path: Path, content_type: str = "application/octet-stream") -> None: ...

    @abstractmethod
    def get_bytes(self, key: str) -> bytes: ...

    @abstractmethod
    def get_file(self, key: str, path: Path) -> Path: ...

    @abstractmethod
    def exists(self, key: str) -> bool: ...

    @abstractmethod
    def size(self, key: str) -> int: ...

    @abstractmethod
    def list(self, prefix: str = "", start_after: str = "") -> Iterator[str]:
        """Keys under a prefix ("datasets/demo/"), recursively, sorted; with ``start_after``, only the keys
        that sort after it (the store skips the others rather than sending them)."""

    @abstractmethod
    def delete(self, key: str) -> None: ...

    @abstractmethod
    def copy(self, source_key: str, dest_key: str) -> None: ...

    @abstractmethod
    def presign_get(self, key: str, expires: timedelta = timedelta(hours=1), *, check_exists: bool = True) -> str:
        """A URL a client can GET the object from without credentials. ``check_exists=False`` skips the
        round trip that checks the object is there (for keys a manifest lists)."""

    def ping(self) -> None:
        """One quick round trip, for readiness: raises ``StorageError`` when the store cannot be reached."""
        self.exists("readyz")

    def delete_prefix(self, prefix: str) -> int:
        keys = list(self.list(prefix))
        for key in keys:
            self.delete(key)
        return len(keys)

    def put_json(self, key: str, value: object) -> None:
        import json

        self.put_bytes(key, json.dumps(value, indent=2, sort_keys=True).encode(), "application/json")

    def get_json(self, key: str) -> Any:
        import json

        return json.loads(self.get_bytes(key))
