"""How a call is built and sent, once for the sync and the async client.

An operation is written as a generator of *steps* (sans-IO): it yields a ``Call`` and is sent back the
``httpx.Response`` (or the ``httpx.TransportError`` the request raised), or yields a ``Sleep`` and is sent back
nothing. ``Client`` performs the steps with ``httpx.Client`` and ``time.sleep``, ``AsyncClient`` awaits them
with ``httpx.AsyncClient`` and ``asyncio.sleep``; what is sent, retried, waited for and answered is written
here and in ``dexfactory_sdk.table`` only once.
"""

from __future__ import annotations

import random
import uuid
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any, TypeVar
from urllib.parse import quote

import httpx
from pydantic import BaseModel

from dexfactory_sdk.errors import ApiConnectionError, ApiError, InvalidIdError, error_for

T = TypeVar("T")

#: Per-call timeout: seconds, an ``httpx.Timeout``, or None for the client's own (``Client(timeout=...)``).
Timeout = float | httpx.Timeout | None

#: Answers that say "not done, try again": the request was refused before it changed anything.
REFUSED = frozenset({429})
#: Answers after which only a request that is safe to repeat is retried.
TRANSIENT = frozenset({500, 502, 503, 504})
#: Transport errors raised before the request left: safe to retry whatever the request.
NOT_SENT = (httpx.ConnectError, httpx.ConnectTimeout, httpx.PoolTimeout)


@dataclass(frozen=True)
class Retry:
    """When and how long to wait before trying a call again.

    Connection errors, 429 and 5xx are retried up to ``attempts`` tries in all, waiting ``Retry-After`` when
    the server sends one (up to ``max_retry_after_s``), else exponential backoff from ``backoff_s`` (doubling,
    jittered, capped at ``max_backoff_s``). A 409 that carries ``Retry-After`` (the same ``Idempotency-Key``
    still in flight, or a job being changed by a worker right now) is retried too.

    GETs and the POSTs the server deduplicates by ``Idempotency-Key`` (jobs, BC runs) are retried after any of
    these. Other POSTs (policies, evaluations, cancels, imports) are retried only when the request cannot have
    had an effect: it was never sent (connect errors) or was refused (429, 409 with ``Retry-After``).
    """

    attempts: int = 5
    backoff_s: float = 0.5
    max_backoff_s: float = 30.0
    max_retry_after_s: float = 300.0

    def delay(self, attempt: int, retry_after: float | None) -> float:
        """Seconds to wait after failed try number ``attempt`` (0-based)."""
        if retry_after is not None:
            return min(retry_after, self.max_retry_after_s)
        base = min(self.max_backoff_s, self.backoff_s * 2**attempt)
        return float(base / 2 + random.uniform(0, base / 2))


@dataclass
class Call:
    """One request: a step that is answered with its ``httpx.Response`` or the transport error it raised."""

    method: str
    path: str
    params: dict[str, Any] | None = None
    body: Any = None
    #: True when repeating the request cannot do the thing twice (GET, or a POST deduplicated by its key).
    repeatable: bool = True
    headers: dict[str, str] = field(default_factory=dict)
    timeout: Timeout = None
    #: A multipart form instead of a JSON body: its files (name → (file name, bytes)) and its text fields.
    files: dict[str, tuple[str, bytes]] | None = None
    form: dict[str, str] | None = None

    def retryable(self, error: ApiError | httpx.TransportError) -> bool:
        if isinstance(error, httpx.TransportError):
            return self.repeatable or isinstance(error, NOT_SENT)
        if error.status_code in REFUSED or (error.status_code == 409 and error.retry_after is not None):
            return True
        return self.repeatable and error.status_code in TRANSIENT

    def request(self, auth: dict[str, str]) -> dict[str, Any]:
        """The arguments of ``httpx.Client.request`` (and of ``httpx.AsyncClient.request``)."""
        timeout = self.timeout if self.timeout is not None else httpx.USE_CLIENT_DEFAULT
        headers = {**auth, **self.headers}
        if self.files is not None:
            return dict(
                method=self.method, url=self.path, params=self.params, files=self.files, data=self.form,
                headers=headers, timeout=timeout,
            )  # fmt: skip
        return dict(
            method=self.method, url=self.path, params=self.params, json=self.body, headers=headers, timeout=timeout
        )


@dataclass(frozen=True)
class Sleep:
    """A step: wait this long (answered with nothing)."""

    seconds: float


#: What an operation is: steps to perform, then its answer.
Steps = Generator[Call | Sleep, Any, T]


def send(call: Call, retry: Retry) -> Steps[httpx.Response]:
    """The one way a call goes out: tried up to ``retry.attempts`` times, an error answer as a typed error."""
    attempts = max(1, retry.attempts)
    for attempt in range(attempts):
        answer = yield call
        if isinstance(answer, httpx.TransportError):
            if attempt + 1 < attempts and call.retryable(answer):
                yield Sleep(retry.delay(attempt, None))
                continue
            raise ApiConnectionError(f"{call.method} {call.path}: {answer!r} ({attempt + 1} tries)") from answer
        if answer.is_success:
            return answer  # type: ignore[no-any-return]
        error = error_for(answer)
        if attempt + 1 < attempts and call.retryable(error):
            yield Sleep(retry.delay(attempt, error.retry_after))
            continue
        raise error
    raise AssertionError("unreachable")


def body_json(body: Any) -> Any:
    """A request body as JSON: a model sends only the fields that were set (the server's defaults fill the
    rest, as they would for the same dict); a dict is sent as it is."""
    if isinstance(body, BaseModel):
        return body.model_dump(mode="json", by_alias=True, exclude_unset=True)
    return body


def post(
    path: str,
    body: Any = None,
    *,
    idempotency_key: str | None = None,
    deduplicated: bool = False,
    timeout: Timeout = None,
) -> Call:
    """A POST with an ``Idempotency-Key`` (the caller's, else a new one reused by every retry of this call)."""
    key = idempotency_key or str(uuid.uuid4())
    headers = {"Idempotency-Key": key}
    return Call("POST", path, body=body_json(body), repeatable=deduplicated, headers=headers, timeout=timeout)


def segment(kind: str, value: str) -> str:
    """An id as one URL path segment, percent-encoded (``?``, ``#``, ``%`` and spaces stay in the id).

    Refused with ``InvalidIdError`` before anything is sent: an empty id (``/jobs/`` is another route), ``.``
    and ``..`` (URL normalisation removes them, so another path would be asked for) and an id with a ``/`` (the
    server decodes ``%2F`` before routing, so ``teleop/episodes`` would reach another route). No id the API
    makes or accepts is any of these."""
    if not isinstance(value, str) or not value:
        raise InvalidIdError(f"no {kind} id: got {value!r}, an id is a non-empty string")
    if "/" in value or value in {".", ".."}:
        raise InvalidIdError(f"{value!r} cannot be a {kind} id: an id has no '/' and is not '.' or '..'")
    return quote(value, safe="")


def params(**values: Any) -> dict[str, Any]:
    return {k: v for k, v in values.items() if v is not None}
