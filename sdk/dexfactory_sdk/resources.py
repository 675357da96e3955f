"""The models the clients answer with: the generated ones (``dexfactory_sdk.models``), plus, for what runs on
the server, a handle back to the client: ``job.wait(progress=True)``, ``job.refresh()``, ``job.cancel()``.

``Job``, ``Policy``, ``BCRun`` and ``Evaluation`` come from ``Client``; ``AsyncJob`` … from ``AsyncClient``,
whose methods are coroutines. Each is its model (same fields), so it compares, dumps and prints as one.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from pydantic import PrivateAttr

from dexfactory_sdk import models

if TYPE_CHECKING:
    from dexfactory_sdk.aio import AsyncClient
    from dexfactory_sdk.client import Client

T = TypeVar("T")

OnProgress = Callable[[Any], None]


class _Sync(models.ApiModel):
    _client: Client | None = PrivateAttr(default=None)

    def _bound(self) -> Client:
        if self._client is None:
            raise RuntimeError("not bound to a client: get it through dexfactory_sdk.Client")
        return self._client


class _Async(models.ApiModel):
    _client: AsyncClient | None = PrivateAttr(default=None)

    def _bound(self) -> AsyncClient:
        if self._client is None:
            raise RuntimeError("not bound to a client: get it through dexfactory_sdk.AsyncClient")
        return self._client


class Job(_Sync, models.Job):
    @property
    def id(self) -> str:
        return self.job_id

    def refresh(self) -> Job:
        return self._bound().get_job(self.job_id)

    def cancel(self) -> Job:
        return self._bound().cancel_job(self.job_id)

    def wait(
        self,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 1.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> Job:
        """Poll until the job ends (see ``Client.wait_for_job``)."""
        return self._bound().wait_for_job(
            self.job_id,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )


class Policy(_Sync, models.Policy):
    @property
    def id(self) -> str:
        return self.policy_id

    def refresh(self) -> Policy:
        return self._bound().get_policy(self.policy_id)

    def wait(
        self,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> Policy:
        return self._bound().wait_for_policy(
            self.policy_id,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )


class BCRun(_Sync, models.BCRun):
    @property
    def id(self) -> str:
        return self.run_id

    def refresh(self) -> BCRun:
        return self._bound().get_bc_run(self.run_id)

    def cancel(self) -> BCRun:
        return self._bound().cancel_bc_run(self.run_id)

    def wait(
        self,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> BCRun:
        return self._bound().wait_for_bc_run(
            self.run_id,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )


class Evaluation(_Sync, models.Evaluation):
    @property
    def id(self) -> str:
        return self.evaluation_id

    def refresh(self) -> Evaluation:
        return self._bound().get_evaluation(self.evaluation_id)

    def cancel(self) -> Evaluation:
        return self._bound().cancel_evaluation(self.evaluation_id)

    def wait(
        self,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> Evaluation:
        return self._bound().wait_for_evaluation(
            self.evaluation_id,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )


class AsyncJob(_Async, models.Job):
    @property
    def id(self) -> str:
        return self.job_id

    async def refresh(self) -> AsyncJob:
        return await self._bound().get_job(self.job_id)

    async def cancel(self) -> AsyncJob:
        return await self._bound().cancel_job(self.job_id)

    async def wait(
        self,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 1.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> AsyncJob:
        return await self._bound().wait_for_job(
            self.job_id,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )


class AsyncPolicy(_Async, models.Policy):
    @property
    def id(self) -> str:
        return self.policy_id

    async def refresh(self) -> AsyncPolicy:
        return await self._bound().get_policy(self.policy_id)

    async def wait(
        self,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> AsyncPolicy:
        return await self._bound().wait_for_policy(
            self.policy_id,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )


class AsyncBCRun(_Async, models.BCRun):
    @property
    def id(self) -> str:
        return self.run_id

    async def refresh(self) -> AsyncBCRun:
        return await self._bound().get_bc_run(self.run_id)

    async def cancel(self) -> AsyncBCRun:
        return await self._bound().cancel_bc_run(self.run_id)

    async def wait(
        self,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> AsyncBCRun:
        return await self._bound().wait_for_bc_run(
            self.run_id,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )


class AsyncEvaluation(_Async, models.Evaluation):
    @property
    def id(self) -> str:
        return self.evaluation_id

    async def refresh(self) -> AsyncEvaluation:
        return await self._bound().get_evaluation(self.evaluation_id)

    async def cancel(self) -> AsyncEvaluation:
        return await self._bound().cancel_evaluation(self.evaluation_id)

    async def wait(
        self,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> AsyncEvaluation:
        return await self._bound().wait_for_evaluation(
            self.evaluation_id,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )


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
