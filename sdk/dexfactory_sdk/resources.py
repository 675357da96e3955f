"""The models the clients answer with: the generated ones (``dexfactory_sdk.models``), plus, for what runs on
the server, a handle back to the client: ``job.wait(progress=True)``, ``job.refresh()``, ``job.cancel()``.

``Job``, ``Policy``, ``BCRun`` and ``Evaluation`` come from ``Client``; ``AsyncJob`` … from ``AsyncClient``,
whose methods are coroutines. Each is its model (same fields), so it compares, dumps and prints as one. What a
handle can do is its row's in ``dexfactory_sdk.table``.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from typing import Any, ClassVar, Generic, Self, TypeVar, Unpack, cast

from pydantic import PrivateAttr

from dexfactory_sdk import models
from dexfactory_sdk.table import BC_RUNS, EVALUATIONS, JOBS, OBJECTS, POLICIES, Resource, WaitOptions

T = TypeVar("T")


class Handle(models.ApiModel):
    """A resource bound to the client that answered it. Each kind names its row of the table, which says what
    it can do: ``class Job(Cancellable, models.Job, resource=JOBS)``."""

    resource: ClassVar[Resource]
    aio: ClassVar[bool] = False
    _client: Any = PrivateAttr(default=None)

    def __init_subclass__(cls, resource: Resource | None = None, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if resource is not None:  # a handle: the clients answer its row with it
            assert hasattr(cls, "cancel") == resource.cancel, cls
            cls.resource = resource
            resource.handles[cls.aio] = cls

    @property
    def id(self) -> str:
        return str(getattr(self, self.resource.id_field))

    def _method(self, op: str) -> Any:
        if self._client is None:
            client = "AsyncClient" if self.aio else "Client"
            raise RuntimeError(f"not bound to a client: get it through dexfactory_sdk.{client}")
        return getattr(self._client, self.resource.method(op))


class SyncHandle(Handle):
    def refresh(self) -> Self:
        return cast(Self, self._method("get")(self.id))

    def wait(self, **options: Unpack[WaitOptions]) -> Self:
        """Poll until it ends (see ``Client.wait_for_<kind>``: progress, timeout, poll_s, on_progress, ...)."""
        return cast(Self, self._method("wait")(self.id, **options))


class Cancellable(SyncHandle):
    def cancel(self) -> Self:
        return cast(Self, self._method("cancel")(self.id))


class AsyncHandle(Handle):
    aio = True

    async def refresh(self) -> Self:
        return cast(Self, await self._method("get")(self.id))

    async def wait(self, **options: Unpack[WaitOptions]) -> Self:
        """Poll until it ends (see ``AsyncClient.wait_for_<kind>``)."""
        return cast(Self, await self._method("wait")(self.id, **options))


class AsyncCancellable(AsyncHandle):
    async def cancel(self) -> Self:
        return cast(Self, await self._method("cancel")(self.id))


class Job(Cancellable, models.Job, resource=JOBS): ...


class Policy(SyncHandle, models.Policy, resource=POLICIES): ...


class BCRun(Cancellable, models.BCRun, resource=BC_RUNS): ...


class Evaluation(Cancellable, models.Evaluation, resource=EVALUATIONS): ...


class Object(SyncHandle, models.ObjectView, resource=OBJECTS): ...


class AsyncJob(AsyncCancellable, models.Job, resource=JOBS): ...


class AsyncPolicy(AsyncHandle, models.Policy, resource=POLICIES): ...


class AsyncBCRun(AsyncCancellable, models.BCRun, resource=BC_RUNS): ...


class AsyncEvaluation(AsyncCancellable, models.Evaluation, resource=EVALUATIONS): ...


class Paginator(Generic[T]):
    """Every item of a list endpoint, fetching pages (``limit`` per page, cursors) as iteration needs them.
    ``pages()`` yields the pages themselves."""

    def __init__(self, fetch: Callable[[str | None], tuple[list[T], str | None]]) -> None:
        self._fetch = fetch

    def pages(self) -> Iterator[list[T]]:
        cursor: str | None = None
        while True:
            items, cursor = self._fetch(cursor)
            yield items
            if not cursor:
                return

    def __iter__(self) -> Iterator[T]:
        for page in self.pages():
            yield from page

    def first(self) -> T | None:
        return next(iter(self), None)


class AsyncPaginator(Generic[T]):
    """``async for item in client.list_jobs()``; ``pages()`` is an async iterator of pages."""

    def __init__(self, fetch: Callable[[str | None], Awaitable[tuple[list[T], str | None]]]) -> None:
        self._fetch = fetch

    async def pages(self) -> AsyncIterator[list[T]]:
        cursor: str | None = None
        while True:
            items, cursor = await self._fetch(cursor)
            yield items
            if not cursor:
                return

    async def __aiter__(self) -> AsyncIterator[T]:
        async for page in self.pages():
            for item in page:
                yield item

    async def to_list(self) -> list[T]:
        return [item async for item in self]


class AsyncObject(AsyncHandle, models.ObjectView, resource=OBJECTS): ...
