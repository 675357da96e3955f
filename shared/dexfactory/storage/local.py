"""Local-folder backend: keys are files under a root folder. Writes go to a temporary file in the same
folder, are fsynced and renamed into place, so a crash never leaves a partial object under its key. Files
get the mode a newly created file gets (0666 less the umask), so teammates on a shared disk can read them."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path

from dexfactory.storage.base import TMP_PREFIX, ObjectNotFoundError, ObjectStore, check_key


def _umask() -> int:
    """The process's umask. ``os.umask`` reads it only by setting it, so this sets it back at once (0077 in
    between: a file another thread creates meanwhile is private rather than world-writable); called once, at
    import, rather than around each write."""
    umask = os.umask(0o077)
    os.umask(umask)
    return umask


#: The mode of the files this backend writes: what ``open`` would give a new file (temporary files are 0600).
FILE_MODE = 0o666 & ~_umask()


class LocalStore(ObjectStore):
    def __init__(self, root: Path | str) -> None:
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self.uri = self.root.as_uri()

    def path(self, key: str) -> Path:
        return self.root / check_key(key)

    def _atomic_write(self, key: str, write: object) -> None:
        target = self.path(key)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=target.parent)
        try:
            os.fchmod(fd, FILE_MODE)
            with os.fdopen(fd, "wb") as f:
                write(f)  # type: ignore[operator]
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
            # The rename itself must reach the disk before a later "written last" marker does.
            dir_fd = os.open(target.parent, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def put_bytes(self, key: str, data: bytes, content_type: str = "application/octet-stream") -> None:
        self._atomic_write(key, lambda f: f.write(data))

    def put_file(self, key: str, path: Path, content_type: str = "application/octet-stream") -> None:
        def write(f: object) -> None:
            with Path(path).open("rb") as src:
                shutil.copyfileobj(src, f)  # type: ignore[arg-type]

        self._atomic_write(key, write)

    def get_bytes(self, key: str) -> bytes:
        try:
            return self.path(key).read_bytes()
        except FileNotFoundError:
            raise ObjectNotFoundError(f"no object {key!r} in {self.uri}") from None

    def get_file(self, key: str, path: Path) -> Path:
        """Copy the object to ``path`` with ``FILE_MODE``, also where ``path`` was already there (a temporary
        file, say), as S3's download leaves it."""
        source = self.path(key)
        if not source.is_file():
            raise ObjectNotFoundError(f"no object {key!r} in {self.uri}")
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, path)
        path.chmod(FILE_MODE)
        return path

    def exists(self, key: str) -> bool:
        return self.path(key).is_file()

    def size(self, key: str) -> int:
        try:
            return self.path(key).stat().st_size
        except FileNotFoundError:
            raise ObjectNotFoundError(f"no object {key!r} in {self.uri}") from None

    def list(self, prefix: str = "", start_after: str = "") -> Iterator[str]:
        folder_part = prefix.rpartition("/")[0]
        if folder_part:
            check_key(folder_part)  # a prefix such as "../" must not walk outside the store
        keys = []
        # Walk only the folder the prefix names (its directory part), not the whole store, and below it only
        # the folders that can hold keys after ``start_after``.
        start = self.root / folder_part if folder_part else self.root
        for dirpath, dirnames, files in os.walk(start):
            here = Path(dirpath).relative_to(self.root).as_posix()
            folder = "" if here == "." else here + "/"
            dirnames[:] = [d for d in dirnames if _may_hold_keys_after(folder + d + "/", start_after)]
            for name in files:
                if name.startswith(TMP_PREFIX):
                    continue
                key = folder + name
                if key.startswith(prefix) and key > start_after:
                    keys.append(key)
        yield from sorted(keys)

    def delete(self, key: str) -> None:
        self.path(key).unlink(missing_ok=True)

    def copy(self, source_key: str, dest_key: str) -> None:
        source = self.path(source_key)
        if not source.is_file():
            raise ObjectNotFoundError(f"no object {source_key!r} in {self.uri}")
        self.put_file(dest_key, source)

    def presign_get(self, key: str, expires: timedelta = timedelta(hours=1), *, check_exists: bool = True) -> str:
        if check_exists and not self.exists(key):
            raise ObjectNotFoundError(f"no object {key!r} in {self.uri}")
        return self.path(key).as_uri()


def _may_hold_keys_after(folder: str, start_after: str) -> bool:
    """Whether some key under ``folder`` (which ends in "/") sorts after ``start_after``."""
    return folder > start_after or start_after.startswith(folder)
