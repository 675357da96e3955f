"""The synchronous client. Every answer is a typed model (``dexfactory_sdk.models``; jobs, policies, BC runs
and evaluations as the handles of ``dexfactory_sdk.resources``); every error a typed exception
(``dexfactory_sdk.errors``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel

from dexfactory_sdk import models
from dexfactory_sdk._base import WAITS, Call, Retry, Timeout, params, post, segment
from dexfactory_sdk.download import Downloader, DownloadReport
from dexfactory_sdk.errors import (
    ApiConnectionError,
    ApiError,
    JobFailedError,
    RateLimitError,
    ResourceFailedError,
    ServerError,
    WaitTimeoutError,
    error_for,
)
from dexfactory_sdk.progress import ProgressBar
from dexfactory_sdk.resources import BCRun, Evaluation, Job, OnProgress, Paginator, Policy

M = TypeVar("M", bound=BaseModel)
Body = BaseModel | dict[str, Any]

#: How long a wait keeps polling through failures (connection errors, 5xx, 429) before it gives up.
WAIT_GIVE_UP_S = 300.0


class Client:
    """:param base_url: the API, e.g. ``http://127.0.0.1:8000``.
    :param api_key: a Bearer API key (``make up`` writes a development key to ``.dexfactory/dev-api-key``).
    :param timeout: seconds for each request (each method's ``timeout=`` overrides it for that call).
    :param retry: when to retry (``Retry(attempts=1)``: never).
    :param http: an ``httpx.Client`` to send the API calls through (its base URL is used as it is).
    :param download_http: the ``httpx.Client`` for dataset files (presigned URLs; no API key is sent there).
    """

    def __init__(
        self,
        base_url: str,
        api_key: str,
        *,
        timeout: float | httpx.Timeout = 30.0,
        retry: Retry | None = None,
        http: httpx.Client | None = None,
        download_http: httpx.Client | None = None,
        timeout_s: float | None = None,  # the earlier name of ``timeout``
    ) -> None:
        timeout = timeout_s if timeout_s is not None else timeout
        self._owns_http = http is None
        self._http = http or httpx.Client(base_url=base_url, timeout=timeout)
        self._timeout = timeout
        self._download_http = download_http
        self._owns_download_http = download_http is None
        self._auth = {"Authorization": f"Bearer {api_key}"}
        self.retry = retry or Retry()
        self._sleep: Callable[[float], None] = time.sleep

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._owns_http:
            self._http.close()
        if self._download_http is not None and self._owns_download_http:
            self._download_http.close()

    # The one way a call goes out: retries, typed errors.
    def _send(self, call: Call, timeout: Timeout = None) -> httpx.Response:
        headers = {**self._auth, **call.headers}
        attempts = max(1, self.retry.attempts)
        for attempt in range(attempts):
            try:
                response = self._http.request(
                    call.method,
                    call.path,
                    params=call.params,
                    json=call.body,
                    headers=headers,
                    timeout=timeout if timeout is not None else httpx.USE_CLIENT_DEFAULT,
                )
            except httpx.TransportError as exc:
                if attempt + 1 < attempts and call.retryable(exc):
                    self._sleep(self.retry.delay(attempt, None))
                    continue
                raise ApiConnectionError(f"{call.method} {call.path}: {exc!r} ({attempt + 1} tries)") from exc
            if response.is_success:
                return response
            error = error_for(response)
            if attempt + 1 < attempts and call.retryable(error):
                self._sleep(self.retry.delay(attempt, error.retry_after))
                continue
            raise error
        raise AssertionError("unreachable")

    def _get(self, call: Call, model: type[M], timeout: Timeout = None) -> M:
        return model.model_validate(self._send(call, timeout).json())

    def _bind(self, model: type[M], data: Any) -> M:
        item = model.model_validate(data)
        item._client = self  # type: ignore[attr-defined]
        return item

    def _one(self, call: Call, model: type[M], timeout: Timeout = None) -> M:
        return self._bind(model, self._send(call, timeout).json())

    def _pages(self, path: str, model: type[M], query: dict[str, Any], bind: bool) -> Paginator[M]:
        def fetch(cursor: str | None) -> tuple[list[M], str | None]:
            page = self._send(Call("GET", path, params={**query, **params(cursor=cursor)})).json()
            items = [self._bind(model, i) if bind else model.model_validate(i) for i in page["items"]]
            return items, page.get("next_cursor")

        return Paginator(fetch)

    def _wait(
        self,
        kind: str,
        resource_id: str,
        get: Callable[[str], M],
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
                current = get(resource_id)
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
            self._sleep(poll_s)

    # Jobs
    def create_job(
        self,
        spec: models.GenerationSpec | dict[str, Any],
        *,
        idempotency_key: str | None = None,
        timeout: Timeout = None,
    ) -> Job:
        """Queue a generation job. Every POST carries an ``Idempotency-Key`` (``idempotency_key``, else a new
        one kept for this call's retries), so a retry never makes a second job; give your own to make a
        replay of the whole call (after a crash, say) answer the same job."""
        return self._one(post("/jobs", spec, idempotency_key=idempotency_key, deduplicated=True), Job, timeout)

    def get_job(self, job_id: str, *, timeout: Timeout = None) -> Job:
        return self._one(Call("GET", f"/jobs/{segment('job', job_id)}"), Job, timeout)

    def list_jobs(self, *, state: models.RunStatus | None = None, page_size: int = 20) -> Paginator[Job]:
        """The tenant's jobs, newest first, fetched a page at a time as you iterate."""
        return self._pages("/jobs", Job, params(limit=page_size, state=state), bind=True)

    def cancel_job(self, job_id: str, *, timeout: Timeout = None) -> Job:
        return self._one(post(f"/jobs/{segment('job', job_id)}/cancel"), Job, timeout)

    def wait_for_job(
        self,
        job: str | models.Job,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 1.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> Job:
        """Poll until the job ends and return it; ``JobFailedError`` when it failed or was cancelled,
        ``WaitTimeoutError`` after ``timeout`` seconds. ``progress=True`` draws a bar on stderr (accepted of
        target, attempts, yield, ETA); ``on_progress`` gets the job after each poll. Connection errors, 5xx
        and 429 do not end the wait (it keeps polling for up to 5 minutes of them in a row)."""
        job_id = job if isinstance(job, str) else job.job_id
        return self._wait(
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
    def list_datasets(self, *, page_size: int = 20) -> Paginator[models.DatasetSummary]:
        return self._pages("/datasets", models.DatasetSummary, params(limit=page_size), bind=False)

    def get_dataset(self, dataset_id: str, *, timeout: Timeout = None) -> models.DatasetManifest:
        """The dataset's manifest."""
        return self._get(Call("GET", f"/datasets/{segment('dataset', dataset_id)}"), models.DatasetManifest, timeout)

    def dataset_files(self, dataset_id: str, *, timeout: Timeout = None) -> models.DatasetFiles:
        """Each file's path, size, SHA-256 and presigned URL (501 ``NotSupportedError`` from a server whose
        store is a local folder)."""
        return self._get(Call("GET", f"/datasets/{segment('dataset', dataset_id)}/files"), models.DatasetFiles, timeout)

    def import_dataset(self, source: str, dataset_id: str, *, timeout: Timeout = None) -> models.DatasetManifest:
        body = models.DatasetImport(source=source, dataset_id=dataset_id)
        return self._get(post("/datasets/import", body), models.DatasetManifest, timeout)

    def fit_skill_distribution(self, dataset_id: str, *, timeout: Timeout = None) -> models.SkillDistributionFit:
        call = post(
            f"/datasets/{segment('dataset', dataset_id)}/fit-skill-distribution", deduplicated=True
        )  # reads only
        return self._get(call, models.SkillDistributionFit, timeout)

    def download_dataset(
        self, dataset_id: str, target: str | Path, *, workers: int = 8, progress: bool = False
    ) -> Path:
        """Download every file into ``target`` (LeRobot v3.0 layout) and return it; see
        ``dexfactory_sdk.download`` (parallel, SHA-256 checked, resumable, fresh URLs on expiry, confined to
        ``target``). ``dexfactory.datasets.open(target)`` reads the result."""
        return self.download_dataset_report(dataset_id, target, workers=workers, progress=progress).root

    def download_dataset_report(
        self, dataset_id: str, target: str | Path, *, workers: int = 8, progress: bool = False
    ) -> DownloadReport:
        """``download_dataset``, answering what it did (files downloaded, resumed, kept; URL refreshes)."""
        downloader = Downloader(
            self._files_http(workers),
            lambda: self.dataset_files(dataset_id),
            Path(target),
            workers=workers,
            retry=self.retry,
            progress=progress,
            sleep=self._sleep,
        )
        return downloader.run()

    def _files_http(self, workers: int) -> httpx.Client:
        if self._download_http is None:
            limits = httpx.Limits(max_connections=max(workers, 8), max_keepalive_connections=max(workers, 8))
            self._download_http = httpx.Client(timeout=self._timeout, limits=limits, follow_redirects=True)
        return self._download_http

    # Policies
    def create_policy(self, spec: models.TrainingSpec | dict[str, Any], *, timeout: Timeout = None) -> Policy:
        return self._one(post("/policies", spec), Policy, timeout)

    def get_policy(self, policy_id: str, *, timeout: Timeout = None) -> Policy:
        return self._one(Call("GET", f"/policies/{segment('policy', policy_id)}"), Policy, timeout)

    def list_policies(self, *, page_size: int = 20) -> Paginator[Policy]:
        return self._pages("/policies", Policy, params(limit=page_size), bind=True)

    def wait_for_policy(
        self,
        policy: str | models.Policy,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> Policy:
        """As ``wait_for_job``, for a training run (timesteps done of the total)."""
        policy_id = policy if isinstance(policy, str) else policy.policy_id
        return self._wait(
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
    def create_bc_run(
        self, spec: models.BCRunSpec | dict[str, Any], *, idempotency_key: str | None = None, timeout: Timeout = None
    ) -> BCRun:
        return self._one(post("/bc-runs", spec, idempotency_key=idempotency_key, deduplicated=True), BCRun, timeout)

    def get_bc_run(self, run_id: str, *, timeout: Timeout = None) -> BCRun:
        return self._one(Call("GET", f"/bc-runs/{segment('BC run', run_id)}"), BCRun, timeout)

    def list_bc_runs(self, *, status: str | None = None, page_size: int = 20) -> Paginator[BCRun]:
        return self._pages("/bc-runs", BCRun, params(limit=page_size, status=status), bind=True)

    def cancel_bc_run(self, run_id: str, *, timeout: Timeout = None) -> BCRun:
        return self._one(post(f"/bc-runs/{segment('BC run', run_id)}/cancel"), BCRun, timeout)

    def wait_for_bc_run(
        self,
        run: str | models.BCRun,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> BCRun:
        """As ``wait_for_job``, for a BC run (epochs done of those planned)."""
        run_id = run if isinstance(run, str) else run.run_id
        return self._wait(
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
    def create_evaluation(self, spec: models.EvaluationSpec | dict[str, Any], *, timeout: Timeout = None) -> Evaluation:
        return self._one(post("/evaluations", spec), Evaluation, timeout)

    def cancel_evaluation(self, evaluation_id: str, *, timeout: Timeout = None) -> Evaluation:
        """A queued evaluation ends ``cancelled`` at once; a running one stops between trials (409 once ended)."""
        return self._one(post(f"/evaluations/{segment('evaluation', evaluation_id)}/cancel"), Evaluation, timeout)

    def get_evaluation(self, evaluation_id: str, *, timeout: Timeout = None) -> Evaluation:
        return self._one(Call("GET", f"/evaluations/{segment('evaluation', evaluation_id)}"), Evaluation, timeout)

    def list_evaluations(self, *, page_size: int = 20) -> Paginator[Evaluation]:
        return self._pages("/evaluations", Evaluation, params(limit=page_size), bind=True)

    def wait_for_evaluation(
        self,
        evaluation: str | models.Evaluation,
        *,
        progress: bool = False,
        timeout: float | None = None,
        poll_s: float = 2.0,
        on_progress: OnProgress | None = None,
        raise_on_failure: bool = True,
    ) -> Evaluation:
        """As ``wait_for_job``, for an evaluation (trials done of all)."""
        evaluation_id = evaluation if isinstance(evaluation, str) else evaluation.evaluation_id
        return self._wait(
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
    def health(self, *, timeout: Timeout = None) -> models.Health:
        return self._get(Call("GET", "/healthz"), models.Health, timeout)

    def readiness(self, *, timeout: Timeout = None) -> models.Readiness:
        """``/readyz``: 503 (``ServiceUnavailableError``) while Redis or the store is unreachable."""
        return self._get(Call("GET", "/readyz"), models.Readiness, timeout)


__all__ = ["ApiError", "Client"]
