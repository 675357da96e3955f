"""The client side's one description of the API's resources: a row per kind (its path, id field, models, which
operations it has, how to wait for it), and the operations written once over any row.

The clients' methods are built from the rows (``create_job = ops.create(JOBS)`` in ``Client`` and in
``AsyncClient``), and so are the handles' (``job.refresh()``, ``job.cancel()``, ``job.wait()``, in
``dexfactory_sdk.resources``) and the remote CLI's groups (``dexfactory jobs|datasets|policies|…``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from inspect import Parameter, Signature
from types import MethodType
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypedDict, TypeVar, Unpack, overload

from pydantic import BaseModel

from dexfactory_sdk import models
from dexfactory_sdk._base import Call, Sleep, Steps, Timeout, params, post, segment, send
from dexfactory_sdk.errors import (
    ApiConnectionError,
    JobFailedError,
    RateLimitError,
    ResourceFailedError,
    ServerError,
    WaitTimeoutError,
)
from dexfactory_sdk.progress import ProgressBar, duration

if TYPE_CHECKING:
    from dexfactory_sdk.aio import AsyncClient
    from dexfactory_sdk.client import Client, Core
    from dexfactory_sdk.resources import Handle

#: How long a wait keeps polling through failures (connection errors, 5xx, 429) before it gives up.
WAIT_GIVE_UP_S = 300.0

OnProgress = Callable[[Any], None]
SyncMethod = TypeVar("SyncMethod")
AsyncMethod = TypeVar("AsyncMethod")


@dataclass(frozen=True)
class Progress:
    fraction: float | None
    text: str


@dataclass(frozen=True)
class Waiting:
    """A long-running resource as a waiter sees it: when it has ended, why, and how far it is."""

    terminal: frozenset[str]
    reason: Callable[[Any], str]
    progress: Callable[[Any], Progress]
    poll_s: float = 2.0
    failed: type[ResourceFailedError] = ResourceFailedError  # raised when it ends other than ``succeeded``


@dataclass(frozen=True)
class Resource:
    """One kind of resource: ``/<path>`` lists and creates, ``/<path>/{id}`` gets, ``…/cancel`` cancels."""

    name: str  # in method names: create_<name>, get_<name>, cancel_<name>, wait_for_<name>
    kind: str  # in words: messages, progress bars, invalid ids
    path: str  # list_<path as a name>: "/bc-runs" lists with list_bc_runs
    id_field: str
    model: type[BaseModel]  # what create, get and cancel answer (the handle, where one is registered)
    spec: type[BaseModel] | None = None  # what create takes; None: nothing to create
    summary: type[BaseModel] | None = None  # what list answers, when not ``model``
    deduplicated: bool = False  # the server deduplicates creates by Idempotency-Key: safe to retry
    cancel: bool = False
    filter: str | None = None  # list's filter by status ("state" for jobs)
    state: str = "status"  # the field that says where it is
    wait: Waiting | None = None
    #: The handle classes the clients answer with (``resources.Job`` for Client, ``AsyncJob`` for AsyncClient).
    handles: dict[bool, type[Handle]] = field(default_factory=dict, compare=False, repr=False)

    @property
    def plural(self) -> str:
        return self.path.strip("/").replace("-", "_")

    def method(self, op: str) -> str:
        """The client method of an operation: ``create``, ``get``, ``list``, ``cancel`` or ``wait``."""
        if op == "list":
            return f"list_{self.plural}"
        return f"wait_for_{self.name}" if op == "wait" else f"{op}_{self.name}"

    def at(self, resource_id: str, suffix: str = "") -> str:
        return f"{self.path}/{segment(self.kind, resource_id)}{suffix}"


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
    p = run.progress
    loss = "" if p.train_loss is None else f" · loss {p.train_loss:.4g}"
    eta = "" if p.eta_s is None or run.status != "running" else f" · {duration(p.eta_s)} to go"
    return Progress(p.fraction, f"{run.status}: epoch {p.epochs_done}/{epochs} · {p.samples_seen} samples{loss}{eta}")


def _evaluation_progress(e: models.Evaluation) -> Progress:
    p = e.progress
    return Progress(_ratio(p.trials_done, p.trials_total), f"{e.status}: {p.trials_done}/{p.trials_total} trials")


def _object_progress(o: models.ObjectView) -> Progress:
    return Progress(1.0 if o.status == "succeeded" else None, f"{o.status}: {o.name} ({o.filename})")


ENDED = frozenset({"succeeded", "failed", "cancelled"})

JOBS = Resource(
    name="job", kind="job", path="/jobs", id_field="job_id", model=models.Job, spec=models.GenerationSpec,
    deduplicated=True, cancel=True, filter="state", state="state",
    wait=Waiting(ENDED, lambda j: "; ".join(j.errors), _job_progress, poll_s=1.0, failed=JobFailedError),
)  # fmt: skip
DATASETS = Resource(
    name="dataset", kind="dataset", path="/datasets", id_field="dataset_id", model=models.DatasetManifest,
    summary=models.DatasetSummary,
)  # fmt: skip
POLICIES = Resource(
    name="policy", kind="policy", path="/policies", id_field="policy_id", model=models.Policy,
    spec=models.TrainingSpec,
    wait=Waiting(frozenset({"succeeded", "failed"}), lambda p: p.error or "", _policy_progress),
)  # fmt: skip
BC_RUNS = Resource(
    name="bc_run", kind="BC run", path="/bc-runs", id_field="run_id", model=models.BCRun, spec=models.BCRunSpec,
    deduplicated=True, cancel=True, filter="status", wait=Waiting(ENDED, lambda r: r.error or "", _bc_progress),
)  # fmt: skip
EVALUATIONS = Resource(
    name="evaluation", kind="evaluation", path="/evaluations", id_field="evaluation_id", model=models.Evaluation,
    spec=models.EvaluationSpec, cancel=True, wait=Waiting(ENDED, lambda e: e.error or "", _evaluation_progress),
)  # fmt: skip

OBJECTS = Resource(  # created by an upload (``Client.upload_object``): a multipart form, not a spec
    name="object", kind="object", path="/objects", id_field="object_id", model=models.ObjectView,
    wait=Waiting(ENDED, lambda o: o.error or "", _object_progress, poll_s=1.0),
)  # fmt: skip

TABLE = (JOBS, DATASETS, POLICIES, BC_RUNS, EVALUATIONS, OBJECTS)


# The operations, each written once for every row and both clients: steps that ``client._run`` performs.


def _answer(client: Core[Any], row: Resource, call: Call) -> Steps[Any]:
    response = yield from send(call, client.retry)
    return client._item(row, response.json())


def _create(
    client: Core[Any], row: Resource, spec: Any, *, idempotency_key: str | None = None, timeout: Timeout = None
) -> Steps[Any]:
    call = post(row.path, spec, idempotency_key=idempotency_key, deduplicated=row.deduplicated, timeout=timeout)
    return _answer(client, row, call)


def _get(client: Core[Any], row: Resource, resource_id: str, *, timeout: Timeout = None) -> Steps[Any]:
    return _answer(client, row, Call("GET", row.at(resource_id), timeout=timeout))


def _cancel(client: Core[Any], row: Resource, resource_id: str, *, timeout: Timeout = None) -> Steps[Any]:
    return _answer(client, row, post(row.at(resource_id, "/cancel"), timeout=timeout))


def _list(client: Core[Any], row: Resource, *, page_size: int, **filters: Any) -> Any:
    return client._pages(row, params(limit=page_size, **filters))


def _wait(
    client: Core[Any],
    row: Resource,
    resource: Any,
    *,
    progress: bool,
    timeout: float | None,
    poll_s: float,
    on_progress: OnProgress | None,
    raise_on_failure: bool,
) -> Steps[Any]:
    waiting = row.wait
    assert waiting is not None
    resource_id = resource if isinstance(resource, str) else getattr(resource, row.id_field)
    deadline = None if timeout is None else time.monotonic() + timeout
    bar = ProgressBar(f"{row.kind} {resource_id}") if progress else None
    failing_since: float | None = None
    last: Any = None
    while True:
        try:
            current = yield from _get(client, row, resource_id)
            failing_since = None
        except (ApiConnectionError, ServerError, RateLimitError) as exc:  # transient: keep polling
            failing_since = failing_since or time.monotonic()
            if time.monotonic() - failing_since > WAIT_GIVE_UP_S:
                raise
            if bar is not None and last is not None:
                shown = waiting.progress(last)
                bar.update(shown.fraction, f"{shown.text} (retrying: {type(exc).__name__})")
        else:
            last, shown, state = current, waiting.progress(current), getattr(current, row.state)
            if on_progress is not None:
                on_progress(current)
            if state in waiting.terminal:
                if bar is not None:
                    bar.close(shown.fraction, shown.text)
                if state != "succeeded" and raise_on_failure:
                    raise waiting.failed(row.kind, resource_id, state, waiting.reason(current), current)
                return current
            if bar is not None:
                bar.update(shown.fraction, shown.text)
        if deadline is not None and time.monotonic() > deadline:
            state = getattr(last, row.state) if last is not None else "unknown"
            raise WaitTimeoutError(f"{row.kind} {resource_id} is still {state} after {timeout} s", last)
        yield Sleep(poll_s)


# Operations as client methods.

KEYWORD = Parameter.KEYWORD_ONLY
TIMEOUT = Parameter("timeout", KEYWORD, default=None)


class Op(Generic[SyncMethod, AsyncMethod]):
    """A method of both clients from one description: its public signature, and ``impl``, which says what to
    send (steps). ``Client`` performs the steps and answers; on ``AsyncClient`` the method is a coroutine. With
    ``steps=False`` the operation answers at once in both (``list_*``: a paginator)."""

    def __init__(
        self,
        impl: Callable[..., Any],
        row: Resource | None,
        params: list[Parameter],
        doc: str,
        *,
        op: str | None = None,
        steps: bool = True,
    ) -> None:
        self.row, self.op = row, op
        signature = Signature([Parameter("self", Parameter.POSITIONAL_OR_KEYWORD), *params])

        def method(*args: Any, **kwargs: Any) -> Any:
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            client, *positional = bound.args
            answer = impl(client, row, *positional, **bound.kwargs)
            return client._run(answer) if steps else answer

        async def coroutine(*args: Any, **kwargs: Any) -> Any:
            return await method(*args, **kwargs)

        self.methods: tuple[Callable[..., Any], Callable[..., Any]] = (method, coroutine if steps else method)
        for function in self.methods:
            function.__doc__ = doc
            function.__signature__ = signature  # type: ignore[attr-defined]

    def __set_name__(self, owner: type, name: str) -> None:
        assert self.op is None or self.row is None or name == self.row.method(self.op), name
        for function in self.methods:
            function.__name__, function.__qualname__ = name, f"{owner.__qualname__}.{name}"

    @overload
    def __get__(self, client: None, owner: type[Core[Any]]) -> Callable[..., Any]: ...
    @overload
    def __get__(self, client: AsyncClient, owner: type[Core[Any]]) -> AsyncMethod: ...
    @overload
    def __get__(self, client: Client, owner: type[Core[Any]]) -> SyncMethod: ...
    def __get__(self, client: Core[Any] | None, owner: type[Core[Any]]) -> Any:
        function = self.methods[owner.aio]
        return function if client is None else MethodType(function, client)


def _id(row: Resource) -> Parameter:
    return Parameter(row.id_field, Parameter.POSITIONAL_OR_KEYWORD)


def create(row: Resource) -> Any:
    key = [Parameter("idempotency_key", KEYWORD, default=None)] if row.deduplicated else []
    doc = f"Create a {row.kind} (202: queued). Every POST carries an ``Idempotency-Key``" + (
        " (``idempotency_key``, else a new one kept for this call's retries), so a retry never makes a second "
        f"{row.kind}; give your own to make a replay of the whole call (after a crash, say) answer the same one."
        if row.deduplicated
        else f"; the server does not deduplicate {row.kind} creates, so a POST that may have arrived is not retried."
    )
    return Op(_create, row, [Parameter("spec", Parameter.POSITIONAL_OR_KEYWORD), *key, TIMEOUT], doc, op="create")


def get(row: Resource) -> Any:
    return Op(_get, row, [_id(row), TIMEOUT], f"The {row.kind}.", op="get")


def cancel(row: Resource) -> Any:
    assert row.cancel, row
    doc = f"Cancel a queued or running {row.kind} (409 ``ConflictError`` once it has ended)."
    return Op(_cancel, row, [_id(row), TIMEOUT], doc, op="cancel")


def listing(row: Resource) -> Any:
    by = [Parameter(row.filter, KEYWORD, default=None)] if row.filter else []
    doc = f"The tenant's {row.plural.replace('_', ' ')}, newest first, fetched a page at a time as you iterate."
    return Op(_list, row, [*by, Parameter("page_size", KEYWORD, default=20)], doc, op="list", steps=False)


def wait_for(row: Resource) -> Any:
    assert row.wait is not None, row
    defaults = {"progress": False, "timeout": None, "poll_s": row.wait.poll_s, "on_progress": None}
    options = [Parameter(n, KEYWORD, default=d) for n, d in {**defaults, "raise_on_failure": True}.items()]
    doc = (
        f"Poll until the {row.kind} ends and return it; ``{row.wait.failed.__name__}`` when it ended otherwise "
        "than succeeded (unless ``raise_on_failure=False``), ``WaitTimeoutError`` after ``timeout`` seconds. "
        f"``progress=True`` draws a bar on stderr; ``on_progress`` gets the {row.kind} after each poll. Connection "
        "errors, 5xx and 429 do not end the wait (it keeps polling for up to 5 minutes of them in a row)."
    )
    first = Parameter(row.id_field.removesuffix("_id"), Parameter.POSITIONAL_OR_KEYWORD)
    return Op(_wait, row, [first, *options], doc, op="wait")


def fetch(path: str, model: type[BaseModel], doc: str, *, row: Resource | None = None, posted: bool = False) -> Any:
    """An operation answering ``model`` from ``path``, after ``/<row>/{id}`` when a row is given. ``posted``: a
    POST that only reads (the server deduplicates it, so it is retried as a GET is)."""

    def steps(client: Core[Any], row: Resource | None, *ids: str, timeout: Timeout = None) -> Steps[Any]:
        where = row.at(ids[0], path) if row is not None else path
        call = post(where, deduplicated=True, timeout=timeout) if posted else Call("GET", where, timeout=timeout)
        response = yield from send(call, client.retry)
        return model.model_validate(response.json())

    return Op(steps, row, [*([_id(row)] if row else []), TIMEOUT], doc)


# What the methods look like to a type checker (the clients declare each method with one of these).

S = TypeVar("S", contravariant=True)
M = TypeVar("M", contravariant=True)
R = TypeVar("R", covariant=True)


class WaitOptions(TypedDict, total=False):
    progress: bool
    timeout: float | None
    poll_s: float
    on_progress: OnProgress | None
    raise_on_failure: bool


class Create(Protocol[S, R]):
    def __call__(self, spec: S | dict[str, Any], /, *, timeout: Timeout = None) -> R: ...


class CreateOnce(Protocol[S, R]):
    def __call__(
        self, spec: S | dict[str, Any], /, *, idempotency_key: str | None = None, timeout: Timeout = None
    ) -> R: ...


class ById(Protocol[R]):
    def __call__(self, resource_id: str, /, *, timeout: Timeout = None) -> R: ...


class Fetch(Protocol[R]):
    def __call__(self, *, timeout: Timeout = None) -> R: ...


class Listing(Protocol[R]):
    def __call__(self, *, page_size: int = 20) -> R: ...


class ListingByState(Protocol[R]):
    def __call__(self, *, state: models.RunStatus | None = None, page_size: int = 20) -> R: ...


class ListingByStatus(Protocol[R]):
    def __call__(self, *, status: models.RunStatus | None = None, page_size: int = 20) -> R: ...


class Waiter(Protocol[M, R]):
    def __call__(self, resource: str | M, /, **options: Unpack[WaitOptions]) -> R: ...
