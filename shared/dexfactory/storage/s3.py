"""S3 backend through the ``minio`` client (MinIO in docker-compose, moto_server in tests, AWS S3).

Objects over 16 MiB go up in multipart parts. Presigned URLs are signed for the *public* endpoint (what
a browser or a laptop reaches), which may differ from the endpoint the services use inside the network.

An endpoint that is briefly unreachable (restarting, a network blip) or answers 5xx is retried with
exponential backoff for up to ``RETRY_BUDGET_S`` seconds (every operation here is idempotent: puts replace
whole objects, deletes and copies can be repeated), then the call fails with ``StorageError``. A missing
object or a refused request (4xx) is never retried.
"""

from __future__ import annotations

import io
import logging
import random
import time
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from dexfactory.storage.base import ObjectNotFoundError, ObjectStore, StorageError, check_key

PART_SIZE = 16 * 1024 * 1024
#: Seconds an operation keeps retrying an unreachable or failing (5xx) endpoint before it gives up.
RETRY_BUDGET_S = 45.0
#: First and longest wait between two tries (doubling from the first, with jitter).
RETRY_FIRST_S = 0.25
RETRY_MAX_S = 5.0
#: Seconds to connect, and to wait for each read, before a try counts as failed (minio's own: 5 minutes,
#: which would let a hung endpoint stall a worker that long).
CONNECT_TIMEOUT_S = 10.0
READ_TIMEOUT_S = 120.0
#: Seconds a readiness probe (``ping``: one try, no retries) waits to connect and for the answer: readiness
#: is a question about now, which the retries above would answer only after ``RETRY_BUDGET_S``.
PING_TIMEOUT_S = 2.0
#: S3 error codes that mean "try again" (the server is busy or failing), not "this request is wrong".
RETRYABLE_CODES = frozenset({"InternalError", "ServiceUnavailable", "SlowDown", "RequestTimeout", "OperationAborted"})

log = logging.getLogger(__name__)


class _RetryableError(Exception):
    """A try that may succeed if repeated: the endpoint unreachable, or a 5xx."""


class S3Settings(BaseModel):
    """Where and how to reach the bucket. ``endpoint`` is host:port without a scheme."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    endpoint: str = Field(min_length=1)
    bucket: str = Field(min_length=3, max_length=63, pattern=r"^[a-z0-9][a-z0-9.\-]+[a-z0-9]$")
    prefix: str = ""
    access_key: str = "minioadmin"
    secret_key: str = "minioadmin"
    secure: bool = False
    region: str = "us-east-1"
    public_endpoint: str | None = None
    public_secure: bool | None = None


class S3Store(ObjectStore):
    def __init__(self, settings: S3Settings, *, create_bucket: bool = True) -> None:
        from minio import Minio

        self.settings = settings
        self.prefix = settings.prefix.strip("/")
        self.uri = f"s3://{settings.bucket}/{self.prefix}".rstrip("/")

        def client(endpoint: str, secure: bool, http_client: Any = None) -> Minio:
            return Minio(
                endpoint, access_key=settings.access_key, secret_key=settings.secret_key, secure=secure,
                region=settings.region, http_client=http_client,
            )  # fmt: skip

        self._client = client(settings.endpoint, settings.secure, _http_client())
        self._probe = client(
            settings.endpoint, settings.secure, _http_client(connect_s=PING_TIMEOUT_S, read_s=PING_TIMEOUT_S, retries=0)
        )
        # Region given, so signing never calls the (possibly unreachable) public endpoint.
        self._signer = client(
            settings.public_endpoint or settings.endpoint,
            settings.secure if settings.public_secure is None else settings.public_secure,
        )
        if create_bucket:
            self._call(self._ensure_bucket)

    def _ensure_bucket(self) -> None:
        if not self._client.bucket_exists(self.settings.bucket):
            self._client.make_bucket(self.settings.bucket)

    def _name(self, key: str) -> str:
        check_key(key)
        return f"{self.prefix}/{key}" if self.prefix else key

    def _call(self, fn: Any, *args: Any, key: str | None = None, **kwargs: Any) -> Any:
        """``fn(*args, **kwargs)``, retried with backoff while the endpoint is unreachable or failing, for
        up to ``RETRY_BUDGET_S``; S3's errors become ``ObjectNotFoundError`` / ``StorageError``."""
        deadline = time.monotonic() + RETRY_BUDGET_S
        wait = RETRY_FIRST_S
        tries = 0
        while True:
            tries += 1
            try:
                return self._try(fn, *args, key=key, **kwargs)
            except _RetryableError as retryable:
                cause = retryable.__cause__
                left = deadline - time.monotonic()
                if left <= 0:
                    raise StorageError(
                        f"S3 endpoint {self.settings.endpoint} failing on {key or self.settings.bucket!r} after "
                        f"{tries} tries over {RETRY_BUDGET_S:g} s: {cause}"
                    ) from cause
                pause = min(wait * random.uniform(0.5, 1.0), left)
                log.warning("S3 %s on %r failed (%s); try %d again in %.2f s", getattr(fn, "__name__", "call"),
                            key, cause, tries + 1, pause)  # fmt: skip
                time.sleep(pause)
                wait = min(wait * 2, RETRY_MAX_S)

    def _try(self, fn: Any, *args: Any, key: str | None = None, **kwargs: Any) -> Any:
        from minio.error import InvalidResponseError, S3Error, ServerError
        from urllib3.exceptions import HTTPError

        try:
            return fn(*args, **kwargs)
        except S3Error as exc:
            if exc.code in {"NoSuchKey", "NoSuchObject"}:
                raise ObjectNotFoundError(f"no object {key!r} in {self.uri}") from None
            if exc.code in RETRYABLE_CODES or _status(exc) >= 500:
                raise _RetryableError() from exc
            raise StorageError(f"S3 error on {key or self.settings.bucket!r}: {exc.code}: {exc.message}") from exc
        except (ServerError, InvalidResponseError) as exc:  # a 5xx (or a proxy's page) without S3's XML body
            if isinstance(exc, ServerError) or _status(exc) >= 500:
                raise _RetryableError() from exc
            raise StorageError(f"S3 error on {key or self.settings.bucket!r}: {exc}") from exc
        except (HTTPError, OSError) as exc:
            raise _RetryableError() from exc

    def put_bytes(self, key: str, data: bytes, content_type: str = "application/octet-stream") -> None:
        name = self._name(key)

        def put() -> None:  # a fresh stream for every try
            self._client.put_object(
                self.settings.bucket, name, io.BytesIO(data), len(data), content_type=content_type, part_size=PART_SIZE
            )

        self._call(put, key=key)

    def put_file(self, key: str, path: Path, content_type: str = "application/octet-stream") -> None:
        self._call(
            self._client.fput_object,
            self.settings.bucket,
            self._name(key),
            str(path),
            content_type=content_type,
            part_size=PART_SIZE,
            key=key,
        )

    def get_bytes(self, key: str) -> bytes:
        def read() -> bytes:
            response = self._client.get_object(self.settings.bucket, self._name(key))
            try:
                return bytes(response.read())
            finally:
                response.close()
                response.release_conn()

        result: bytes = self._call(read, key=key)
        return result

    def get_file(self, key: str, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._call(self._client.fget_object, self.settings.bucket, self._name(key), str(path), key=key)
        return path

    def exists(self, key: str) -> bool:
        try:
            self.size(key)
            return True
        except ObjectNotFoundError:
            return False

    def size(self, key: str) -> int:
        stat = self._call(self._client.stat_object, self.settings.bucket, self._name(key), key=key)
        return int(stat.size)

    def list(self, prefix: str = "", start_after: str = "") -> Iterator[str]:
        full = (f"{self.prefix}/" if self.prefix else "") + prefix
        after = self._name(start_after) if start_after else ""
        if after < full:  # every key under the prefix sorts after it
            after = ""
        elif not after.startswith(full):  # none does
            return
        names = self._names(full, after)
        if after:  # SeaweedFS (4.48) skips the keys under ``after + "/"`` where ``after`` names a folder
            names |= self._names(after + "/", "")
        strip = len(self.prefix) + 1 if self.prefix else 0
        yield from sorted(name[strip:] for name in names if name > after)

    def _names(self, prefix: str, start_after: str) -> set[str]:
        objects = self._call(
            lambda: list(
                self._client.list_objects(
                    self.settings.bucket, prefix=prefix, recursive=True, start_after=start_after or None
                )
            )
        )
        return {o.object_name for o in objects}

    def ping(self) -> None:
        try:
            self._probe.bucket_exists(self.settings.bucket)
        except Exception as exc:  # unreachable, timed out, refused credentials: not ready, whichever
            raise StorageError(f"S3 endpoint {self.settings.endpoint} did not answer: {exc}") from exc

    def delete(self, key: str) -> None:
        self._call(self._client.remove_object, self.settings.bucket, self._name(key), key=key)

    def copy(self, source_key: str, dest_key: str) -> None:
        from minio.commonconfig import CopySource

        self._call(
            self._client.copy_object,
            self.settings.bucket,
            self._name(dest_key),
            CopySource(self.settings.bucket, self._name(source_key)),
            key=source_key,
        )

    def presign_get(self, key: str, expires: timedelta = timedelta(hours=1), *, check_exists: bool = True) -> str:
        if check_exists and not self.exists(key):
            raise ObjectNotFoundError(f"no object {key!r} in {self.uri}")
        url: str = self._signer.presigned_get_object(self.settings.bucket, self._name(key), expires=expires)
        return url


def _status(exc: Exception) -> int:
    """The HTTP status of a minio error, 0 when it has none."""
    response = getattr(exc, "response", None)
    status = getattr(response, "status", None)
    if status is None:
        status = getattr(exc, "_code", 0)
    return int(status) if isinstance(status, int) else 0


def _http_client(connect_s: float = CONNECT_TIMEOUT_S, read_s: float = READ_TIMEOUT_S, retries: int = 5) -> Any:
    """minio's connection pool with bounded timeouts (and its own quick retries of a failed connection)."""
    import os

    import certifi
    import urllib3

    return urllib3.PoolManager(
        timeout=urllib3.Timeout(connect=connect_s, read=read_s),
        maxsize=10,
        cert_reqs="CERT_REQUIRED",
        ca_certs=os.environ.get("SSL_CERT_FILE") or certifi.where(),
        retries=urllib3.Retry(total=retries, backoff_factor=0.2, status_forcelist=[500, 502, 503, 504]),
    )
