"""The asynchronous client (``httpx.AsyncClient``): the same methods as ``Client``, as coroutines.
Every answer is a typed model (``dexfactory_sdk.models``; jobs, policies, BC runs
and evaluations as the handles of ``dexfactory_sdk.resources``, their ``Async`` forms); every error a typed exception
(``dexfactory_sdk.errors``)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel

from dexfactory_sdk import models
from dexfactory_sdk._base import WAITS, Call, Retry, Timeout, params, post, segment
from dexfactory_sdk.download import Downloader, DownloadReport
from dexfactory_sdk.errors import (
    ApiConnectionError,
    JobFailedError,
    RateLimitError,
    ResourceFailedError,
    ServerError,
    WaitTimeoutError,
    error_for,
)
from dexfactory_sdk.progress import ProgressBar
from dexfactory_sdk.resources import AsyncBCRun, AsyncEvaluation, AsyncJob, AsyncPaginator, AsyncPolicy, OnProgress

M = TypeVar("M", bound=BaseModel)
Body = BaseModel | dict[str, Any]

#: How long a wait keeps polling through failures (connection errors, 5xx, 429) before it gives up.
WAIT_GIVE_UP_S = 300.0


class AsyncClient:
    """:param base_url: the API, e.g. ``http://127.0.0.1:8000``.
    :param api_key: a Bearer API key (``make up`` writes a development key to ``.dexfactory/dev-api-key``).
    :param timeout: seconds for each request (each method's ``timeout=`` overrides it for that call).
    :param retry: when to retry (``Retry(attempts=1)``: never).
    :param http: an ``httpx.AsyncClient`` to send the API calls through (its base URL is used as it is).
    :param download_http: the ``httpx.Client`` for dataset files (presigned URLs; no API key is sent there).
    """

    def __init__(
        self,
        base_url: str,
        api_key: str,
        *,
        timeout: float | httpx.Timeout = 30.0,
        retry: Retry | None = None,
        http: httpx.AsyncClient | None = None,
        download_http: httpx.Client | None = None,
        timeout_s: float | None = None,  # the earlier name of ``timeout``
    ) -> None:
        timeout = timeout_s if timeout_s is not None else timeout
        self._owns_http = http is None
        self._http = http or httpx.AsyncClient(base_url=base_url, timeout=timeout)
        self._timeout = timeout
        self._download_http = download_http
        self._owns_download_http = download_http is None
        self._auth = {"Authorization": f"Bearer {api_key}"}
        self.retry = retry or Retry()
        self._sleep: Callable[[float], Awaitable[None]] = asyncio.sleep

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        if self._owns_http:
            await self._http.aclose()
        if self._download_http is not None and self._owns_download_http:
            self._download_http.close()  # a sync pool: downloads run in threads

    # The one way a call goes out: retries, typed errors.
    async def _send(self, call: Call, timeout: Timeout = None) -> httpx.Response:
        headers = {**self._auth, **call.headers}
        attempts = max(1, self.retry.attempts)
        for attempt in range(attempts):
            try:
                response = await self._http.request(
                    call.method,
                    call.path,
                    params=call.params,
                    json=call.body,
                    headers=headers,
                    timeout=timeout if timeout is not None else httpx.USE_CLIENT_DEFAULT,
                )
            except httpx.TransportError as exc:
                if attempt + 1 < attempts and call.retryable(exc):
                    await self._sleep(self.retry.delay(attempt, None))
                    continue
                raise ApiConnectionError(f"{call.method} {call.path}: {exc!r} ({attempt + 1} tries)") from exc
            if response.is_success:
                return response
            error = error_for(response)
            if attempt + 1 < attempts and call.retryable(error):
                await self._sleep(self.retry.delay(attempt, error.retry_after))
                continue
            raise error
        raise AssertionError("unreachable")

    async def _get(self, call: Call, model: type[M], timeout: Timeout = None) -> M:
        return model.model_validate((await self._send(call, timeout)).json())

    def _bind(self, model: type[M], data: Any) -> M:
        item = model.model_validate(data)
        item._client = self  # type: ignore[attr-defined]
        return item

    async def _one(self, call: Call, model: type[M], timeout: Timeout = None) -> M:
        return self._bind(model, (await self._send(call, timeout)).json())

    def _pages(self, path: str, model: type[M], query: dict[str, Any], bind: bool) -> AsyncPaginator[M]:
        async def fetch(cursor: str | None) -> tuple[list[M], str | None]:
            page = (await self._send(Call("GET", path, params={**query, **params(cursor=cursor)}))).json()
            items = [self._bind(model, i) if bind else model.model_validate(i) for i in page["items"]]
            return items, page.get("next_cursor")

        return AsyncPaginator(fetch)

    async def _wait(
        self,
        kind: str,
        resource_id: str,
        get: Callable[[str], Awaitable[M]],
        *,
        progress: bool,
        timeout: float | None,
        poll_s: float,
        on_progress: OnProgress | None,
        raise_on_failure: bool,
    ) -> M:
        spec = WAITS[kind]
        deadline = None if timeout is None else time.monotonic() + timeout
        bar = ProgressBar(f"{spec.kind} {resource_id}") if progress else None
        failing_since: float | None = None
        last: M | None = None
        while True:
            try:
                current = await get(resource_id)
                failing_since = None
            except (ApiConnectionError, ServerError, RateLimitError) as exc:  # transient: keep polling
                failing_since = failing_since or time.monotonic()
                if time.monotonic() - failing_since > WAIT_GIVE_UP_S:
                    raise
                if bar is not None and last is not None:
                    shown = spec.progress(last)
                    bar.update(shown.fraction, f"{shown.text} (retrying: {type(exc).__name__})")
            else:
                last = current
                shown = spec.progress(current)
                if on_progress is not None:
                    on_progress(current)
                state = spec.state(current)
                if state in spec.terminal:
                    if bar is not None:
                        bar.close(shown.fraction, shown.text)
                    if state != spec.ok and raise_on_failure:
                        error = JobFailedError if kind == "job" else ResourceFailedError
                        raise error(spec.kind, resource_id, state, spec.reason(current), current)
                    return current
                if bar is not None:
                    bar.update(shown.fraction, shown.text)
            if deadline is not None and time.monotonic() > deadline:
                state = spec.state(last) if last is not None else "unknown"
                raise WaitTimeoutError(f"{spec.kind} {resource_id} is still {state} after {timeout} s", last)
            await self._sleep(poll_s)

    # Jobs
    async def create_job(
        self,
        spec: models.GenerationSpec | dict[str, Any],
        *,
        idempotency_key: str | None = None,
        timeout: Timeout = None,
    ) -> AsyncJob:
        """Queue a generation job. Every POST carries an ``Idempotency-Key`` (``idempotency_key``, else a new
        one kept for this call's retries), so a retry never makes a second job; give your own to make a
        replay of the whole call (after a crash, say) answer the same job."""
        return await self._one(
            post("/jobs", spec, idempotency_key=idempotency_key, deduplicated=True), AsyncJob, timeout
        )

    async def get_job(self, job_id: str, *, timeout: Timeout = None) -> AsyncJob:
        return await self._one(Call("GET", f"/jobs/{segment('job', job_id)}"), AsyncJob, timeout)

    def list_jobs(self, *, state: models.RunStatus | None = None, page_size: int = 20) -> AsyncPaginator[AsyncJob]:
        """The tenant's jobs, newest first, fetched a page at a time as you iterate."""
        return self._pages("/jobs", AsyncJob, params(limit=page_size, state=state), bind=True)

    async def cancel_job(self, job_id: str, *, timeout: Timeout = None) -> AsyncJob:
        return await self._one(post(f"/jobs/{segment('job', job_id)}/cancel"), AsyncJob, timeout)

    async def wait_for_job(
        self,
        job: str | models.Job,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 1.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> AsyncJob:
        """Poll until the job ends and return it; ``JobFailedError`` when it failed or was cancelled,
        ``WaitTimeoutError`` after ``timeout`` seconds. ``progress=True`` draws a bar on stderr (accepted of
        target, attempts, yield, ETA); ``on_progress`` gets the job after each poll. Connection errors, 5xx
        and 429 do not end the wait (it keeps polling for up to 5 minutes of them in a row)."""
        job_id = job if isinstance(job, str) else job.job_id
        return await self._wait(
            "job",
            job_id,
            self.get_job,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )

    # Datasets
    def list_datasets(self, *, page_size: int = 20) -> AsyncPaginator[models.DatasetSummary]:
        return self._pages("/datasets", models.DatasetSummary, params(limit=page_size), bind=False)

    async def get_dataset(self, dataset_id: str, *, timeout: Timeout = None) -> models.DatasetManifest:
        """The dataset's manifest."""
        return await self._get(
            Call("GET", f"/datasets/{segment('dataset', dataset_id)}"), models.DatasetManifest, timeout
        )

    async def dataset_files(self, dataset_id: str, *, timeout: Timeout = None) -> models.DatasetFiles:
        """Each file's path, size, SHA-256 and presigned URL (501 ``NotSupportedError`` from a server whose
        store is a local folder)."""
        return await self._get(
            Call("GET", f"/datasets/{segment('dataset', dataset_id)}/files"), models.DatasetFiles, timeout
        )

    async def import_dataset(self, source: str, dataset_id: str, *, timeout: Timeout = None) -> models.DatasetManifest:
        body = models.DatasetImport(source=source, dataset_id=dataset_id)
        return await self._get(post("/datasets/import", body), models.DatasetManifest, timeout)

    async def fit_skill_distribution(self, dataset_id: str, *, timeout: Timeout = None) -> models.SkillDistributionFit:
        call = post(
            f"/datasets/{segment('dataset', dataset_id)}/fit-skill-distribution", deduplicated=True
        )  # reads only
        return await self._get(call, models.SkillDistributionFit, timeout)

    async def download_dataset(
        self, dataset_id: str, target: str | Path, *, workers: int = 8, progress: bool = False
    ) -> Path:
        """Download every file into ``target`` (LeRobot v3.0 layout) and return it; see
        ``dexfactory_sdk.download`` (parallel, SHA-256 checked, resumable, fresh URLs on expiry, confined to
        ``target``). ``dexfactory.datasets.open(target)`` reads the result."""
        return (await self.download_dataset_report(dataset_id, target, workers=workers, progress=progress)).root

    async def download_dataset_report(
        self, dataset_id: str, target: str | Path, *, workers: int = 8, progress: bool = False
    ) -> DownloadReport:
        """``download_dataset``, answering what it did (files downloaded, resumed, kept; URL refreshes)."""
        # The files go through a thread pool sharing one sync connection pool; a fresh listing (expired URLs)
        # is asked of this client on its own event loop.
        loop = asyncio.get_running_loop()
        first = await self.dataset_files(dataset_id)
        listings = [first]

        def list_files() -> models.DatasetFiles:
            if listings:
                return listings.pop()
            return asyncio.run_coroutine_threadsafe(self.dataset_files(dataset_id), loop).result()

        def run() -> DownloadReport:
            downloader = Downloader(
                self._files_http(workers),
                list_files,
                Path(target),
                workers=workers,
                retry=self.retry,
                progress=progress,
            )
            return downloader.run()

        return await asyncio.to_thread(run)

    def _files_http(self, workers: int) -> httpx.Client:
        if self._download_http is None:
            limits = httpx.Limits(max_connections=max(workers, 8), max_keepalive_connections=max(workers, 8))
            self._download_http = httpx.Client(timeout=self._timeout, limits=limits, follow_redirects=True)
        return self._download_http

    # Policies
    async def create_policy(
        self, spec: models.TrainingSpec | dict[str, Any], *, timeout: Timeout = None
    ) -> AsyncPolicy:
        return await self._one(post("/policies", spec), AsyncPolicy, timeout)

    async def get_policy(self, policy_id: str, *, timeout: Timeout = None) -> AsyncPolicy:
        return await self._one(Call("GET", f"/policies/{segment('policy', policy_id)}"), AsyncPolicy, timeout)

    def list_policies(self, *, page_size: int = 20) -> AsyncPaginator[AsyncPolicy]:
        return self._pages("/policies", AsyncPolicy, params(limit=page_size), bind=True)

    async def wait_for_policy(
        self,
        policy: str | models.Policy,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> AsyncPolicy:
        """As ``wait_for_job``, for a training run (timesteps done of the total)."""
        policy_id = policy if isinstance(policy, str) else policy.policy_id
        return await self._wait(
            "policy",
            policy_id,
            self.get_policy,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )

    # BC runs
    async def create_bc_run(
        self, spec: models.BCRunSpec | dict[str, Any], *, idempotency_key: str | None = None, timeout: Timeout = None
    ) -> AsyncBCRun:
        return await self._one(
            post("/bc-runs", spec, idempotency_key=idempotency_key, deduplicated=True), AsyncBCRun, timeout
        )

    async def get_bc_run(self, run_id: str, *, timeout: Timeout = None) -> AsyncBCRun:
        return await self._one(Call("GET", f"/bc-runs/{segment('BC run', run_id)}"), AsyncBCRun, timeout)

    def list_bc_runs(self, *, status: str | None = None, page_size: int = 20) -> AsyncPaginator[AsyncBCRun]:
        return self._pages("/bc-runs", AsyncBCRun, params(limit=page_size, status=status), bind=True)

    async def cancel_bc_run(self, run_id: str, *, timeout: Timeout = None) -> AsyncBCRun:
        return await self._one(post(f"/bc-runs/{segment('BC run', run_id)}/cancel"), AsyncBCRun, timeout)

    async def wait_for_bc_run(
        self,
        run: str | models.BCRun,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> AsyncBCRun:
        """As ``wait_for_job``, for a BC run (epochs done of those planned)."""
        run_id = run if isinstance(run, str) else run.run_id
        return await self._wait(
            "bc_run",
            run_id,
            self.get_bc_run,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )

    # Evaluations
    async def create_evaluation(
        self, spec: models.EvaluationSpec | dict[str, Any], *, timeout: Timeout = None
    ) -> AsyncEvaluation:
        return await self._one(post("/evaluations", spec), AsyncEvaluation, timeout)

    async def cancel_evaluation(self, evaluation_id: str, *, timeout: Timeout = None) -> AsyncEvaluation:
        """A queued evaluation ends ``cancelled`` at once; a running one stops between trials (409 once ended)."""
        return await self._one(
            post(f"/evaluations/{segment('evaluation', evaluation_id)}/cancel"), AsyncEvaluation, timeout
        )

    async def get_evaluation(self, evaluation_id: str, *, timeout: Timeout = None) -> AsyncEvaluation:
        return await self._one(
            Call("GET", f"/evaluations/{segment('evaluation', evaluation_id)}"), AsyncEvaluation, timeout
        )

    def list_evaluations(self, *, page_size: int = 20) -> AsyncPaginator[AsyncEvaluation]:
        return self._pages("/evaluations", AsyncEvaluation, params(limit=page_size), bind=True)

    async def wait_for_evaluation(
        self,
        evaluation: str | models.Evaluation,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> AsyncEvaluation:
        """As ``wait_for_job``, for an evaluation (trials done of all)."""
        evaluation_id = evaluation if isinstance(evaluation, str) else evaluation.evaluation_id
        return await self._wait(
            "evaluation",
            evaluation_id,
            self.get_evaluation,
            progress=progress,
            timeout=timeout,
            poll_s=poll_s,
            on_progress=on_progress,
            raise_on_failure=raise_on_failure,
        )

    # Health
    async def health(self, *, timeout: Timeout = None) -> models.Health:
        return await self._get(Call("GET", "/healthz"), models.Health, timeout)

    async def readiness(self, *, timeout: Timeout = None) -> models.Readiness:
        """``/readyz``: 503 (``ServiceUnavailableError``) while Redis or the store is unreachable."""
        return await self._get(Call("GET", "/readyz"), models.Readiness, timeout)


__all__ = ["AsyncClient"]
