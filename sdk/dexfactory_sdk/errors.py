"""Typed exceptions: one class per kind of answer, each carrying the API's own words.

``ApiError`` (an HTTP error answer) has ``status_code``, ``detail`` (the body's ``detail``), the httpx
``response`` and ``retry_after`` (seconds, from ``Retry-After``: 429 and some 409s carry it).
``ValidationError`` (422) parses FastAPI's and
pydantic's error list into ``FieldError``s that name the field and, when the server says it, the allowed range.
"""

from __future__ import annotations

import email.utils
import time
from dataclasses import dataclass, field
from typing import Any

import httpx


class DexfactoryError(Exception):
    """Base of every exception the SDK raises on its own."""


class InvalidIdError(DexfactoryError, ValueError):
    """An id the SDK refuses before sending anything: empty, or not something one URL path segment can carry."""


class ApiConnectionError(DexfactoryError):
    """The API could not be reached (or stopped answering) after every retry."""


class ApiError(DexfactoryError):
    """The API answered with an error status."""

    def __init__(
        self, status_code: int, detail: Any, response: httpx.Response | None = None, *, retry_after: float | None = None
    ) -> None:
        self.status_code, self.detail, self.response, self.retry_after = status_code, detail, response, retry_after
        super().__init__(f"{status_code}: {self.message}")

    @property
    def message(self) -> str:
        return str(self.detail)


class BadRequestError(ApiError):
    """400: the body is not readable JSON."""


class AuthenticationError(ApiError):
    """401: no API key, or not a valid one."""


class PermissionDeniedError(AuthenticationError):
    """403: the key is valid but may not do this."""


class NotFoundError(ApiError):
    """404: no such job, dataset, policy, BC run or evaluation for this tenant (another tenant's is a 404 too)."""


class ConflictError(ApiError):
    """409: e.g. the dataset exists and ``append`` is false, or the job or run has already ended."""


@dataclass(frozen=True)
class FieldError:
    """One invalid value: ``field`` is the dotted path inside the body (``object_distribution.eps1``) or the
    header/parameter name; ``allowed`` the range or rule when the server gave one (``≥ 1``, ``(0, 2]``)."""

    loc: tuple[str | int, ...]
    msg: str
    type: str = ""
    input: Any = None
    ctx: dict[str, Any] = field(default_factory=dict)

    @property
    def where(self) -> str:
        """``body``, ``query``, ``path`` or ``header`` (empty when the server did not say)."""
        return str(self.loc[0]) if self.loc and self.loc[0] in {"body", "query", "path", "header"} else ""

    @property
    def field(self) -> str:
        parts = self.loc[1:] if self.where else self.loc
        return ".".join(str(p) for p in parts) or (self.where or "request")

    @property
    def allowed(self) -> str | None:
        bounds = {"ge": "≥", "gt": ">", "le": "≤", "lt": "<"}
        found = [f"{sign} {self.ctx[key]}" for key, sign in bounds.items() if key in self.ctx]
        if found:
            return " and ".join(found)
        for key, words in (
            ("pattern", "matching {}"),
            ("expected", "one of {}"),
            ("min_length", "at least {} long"),
            ("max_length", "at most {} long"),
        ):
            if key in self.ctx:
                return words.format(self.ctx[key])
        return None

    def __str__(self) -> str:
        text = f"{self.field}: {self.msg}"
        allowed = self.allowed
        # Pydantic's messages usually state the bound already ("less than or equal to 100000"): add it only
        # when the message does not name its value.
        if allowed and not any(str(v) in self.msg for v in self.ctx.values()):
            text += f" (allowed: {allowed})"
        return text

    @classmethod
    def parse(cls, item: Any) -> FieldError:
        if not isinstance(item, dict):
            return cls(loc=(), msg=str(item))
        ctx = item.get("ctx")
        return cls(
            loc=tuple(item.get("loc") or ()),
            msg=str(item.get("msg", "")),
            type=str(item.get("type", "")),
            input=item.get("input"),
            ctx=ctx if isinstance(ctx, dict) else {},
        )


class ValidationError(ApiError):
    """422: an invalid request; ``errors`` lists every invalid value with its field and allowed range.
    (Also raised for an ``Idempotency-Key`` reused with another body: its field is ``Idempotency-Key``.)"""

    @property
    def errors(self) -> list[FieldError]:
        if isinstance(self.detail, list):
            return [FieldError.parse(e) for e in self.detail]
        return [FieldError(loc=(), msg=str(self.detail))]

    @property
    def fields(self) -> list[str]:
        return [e.field for e in self.errors]

    @property
    def message(self) -> str:
        return "; ".join(str(e) for e in self.errors)


class RateLimitError(ApiError):
    """429: the factory (or this tenant) is busy; ``retry_after`` says when to try again (seconds)."""


class NotSupportedError(ApiError):
    """501: this server cannot do it, e.g. dataset download URLs from a server whose store is a local folder."""


class ServerError(ApiError):
    """5xx: the API failed."""


class ServiceUnavailableError(ServerError):
    """503: Redis or the object store is unreachable from the API."""


class ResourceFailedError(DexfactoryError):
    """A wait saw a job, policy, BC run or evaluation end without succeeding; ``resource`` is its last view."""

    def __init__(self, kind: str, resource_id: str, state: str, reason: str, resource: Any = None) -> None:
        self.kind, self.resource_id, self.state, self.reason, self.resource = kind, resource_id, state, reason, resource
        super().__init__(f"{kind} {resource_id} {state}: {reason or 'no error recorded'}")


class JobFailedError(ResourceFailedError):
    """``wait_for_job`` saw the job fail or be cancelled; ``job`` is its last view."""

    @property
    def job(self) -> Any:
        return self.resource


class WaitTimeoutError(DexfactoryError, TimeoutError):
    """A wait's ``timeout`` passed before the resource ended; ``resource`` is its last view."""

    def __init__(self, message: str, resource: Any = None) -> None:
        self.resource = resource
        super().__init__(message)


class DownloadError(DexfactoryError, OSError):
    """A dataset file could not be downloaded."""


class ChecksumMismatchError(DownloadError):
    """A downloaded file's bytes do not match the manifest's SHA-256 (nothing is left under its name)."""


_BY_STATUS: dict[int, type[ApiError]] = {
    400: BadRequestError,
    401: AuthenticationError,
    403: PermissionDeniedError,
    404: NotFoundError,
    409: ConflictError,
    422: ValidationError,
    429: RateLimitError,
    501: NotSupportedError,
    503: ServiceUnavailableError,
}


def retry_after_s(response: httpx.Response) -> float | None:
    """``Retry-After`` in seconds (a number or an HTTP date), None when absent or unreadable."""
    value = response.headers.get("Retry-After")
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def error_for(response: httpx.Response) -> ApiError:
    try:
        body = response.json()
        detail: Any = body.get("detail", body) if isinstance(body, dict) else body
    except ValueError:
        detail = response.text or response.reason_phrase
    status = response.status_code
    cls = _BY_STATUS.get(status) or (ServerError if status >= 500 else ApiError)
    return cls(status, detail, response, retry_after=retry_after_s(response))
