"""What the sync and the async client share: the retry policy, how a call is built and its answer read,
and what each kind of long-running resource looks like while one waits for it."""

from __future__ import annotations

import random
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import quote

import httpx
from pydantic import BaseModel

from dexfactory_sdk import models
from dexfactory_sdk.errors import ApiError, InvalidIdError
from dexfactory_sdk.progress import duration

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
    method: str
    path: str
    params: dict[str, Any] | None = None
    body: Any = None
    #: True when repeating the request cannot do the thing twice (GET, or a POST deduplicated by its key).
    repeatable: bool = True
    headers: dict[str, str] = field(default_factory=dict)

    def retryable(self, error: ApiError | httpx.TransportError) -> bool:
        if isinstance(error, httpx.TransportError):
            return self.repeatable or isinstance(error, NOT_SENT)
        if error.status_code in REFUSED or (error.status_code == 409 and error.retry_after is not None):
            return True
        return self.repeatable and error.status_code in TRANSIENT


def body_json(body: Any) -> Any:
    """A request body as JSON: a model sends only the fields that were set (the server's defaults fill the
    rest, as they would for the same dict); a dict is sent as it is."""
    if isinstance(body, BaseModel):
        return body.model_dump(mode="json", by_alias=True, exclude_unset=True)
    return body


def post(path: str, body: Any = None, *, idempotency_key: str | None = None, deduplicated: bool = False) -> Call:
    """A POST with an ``Idempotency-Key`` (the caller's, else a new one reused by every retry of this call)."""
    key = idempotency_key or str(uuid.uuid4())
    return Call("POST", path, body=body_json(body), repeatable=deduplicated, headers={"Idempotency-Key": key})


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


@dataclass(frozen=True)
class Progress:
    fraction: float | None
    text: str


@dataclass(frozen=True)
class WaitSpec:
    """A long-running resource as a waiter sees it."""

    kind: str
    state: Callable[[Any], str]
    ok: str
    terminal: frozenset[str]
    reason: Callable[[Any], str]
    progress: Callable[[Any], Progress]


def _ratio(done: float, total: float) -> float | None:
    return done / total if total > 0 else None


def _job_progress(job: models.Job) -> Progress:
    p = job.progress
    eta = f" · ETA {duration(p.eta_s)}" if p.eta_s is not None and job.state == "running" else ""
    text = f"{job.state}: {p.accepted}/{p.target} accepted · {p.attempted} attempts · yield {p.yield_:.0%}{eta}"
    return Progress(_ratio(p.accepted, p.target), text)


def _policy_progress(policy: models.Policy) -> Progress:
    total = policy.spec.total_timesteps
    return Progress(_ratio(policy.timesteps_done, total), f"{policy.status}: {policy.timesteps_done}/{total} timesteps")


def _bc_progress(run: models.BCRun) -> Progress:
    epochs = run.spec.optimisation.epochs
    return Progress(run.progress, f"{run.status}: epoch {run.epochs_done}/{epochs} · {run.samples_seen} samples")


def _evaluation_progress(evaluation: models.Evaluation) -> Progress:
    p = evaluation.progress
    return Progress(
        _ratio(p.trials_done, p.trials_total), f"{evaluation.status}: {p.trials_done}/{p.trials_total} trials"
    )


WAITS = {
    "job": WaitSpec(
        "job",
        lambda r: r.state,
        "succeeded",
        frozenset({"succeeded", "failed", "cancelled"}),
        lambda r: "; ".join(r.errors),
        _job_progress,
    ),
    "policy": WaitSpec(
        "policy",
        lambda r: r.status,
        "succeeded",
        frozenset({"succeeded", "failed"}),
        lambda r: r.error or "",
        _policy_progress,
    ),
    "bc_run": WaitSpec(
        "BC run",
        lambda r: r.status,
        "succeeded",
        frozenset({"succeeded", "failed", "cancelled"}),
        lambda r: r.error or "",
        _bc_progress,
    ),
    "evaluation": WaitSpec(
        "evaluation",
        lambda r: r.status,
        "succeeded",
        frozenset({"succeeded", "failed", "cancelled"}),
        lambda r: r.error or "",
        _evaluation_progress,
    ),
}
