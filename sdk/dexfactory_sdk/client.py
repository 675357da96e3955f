"""The clients. Every answer is a typed model (``dexfactory_sdk.models``; jobs, policies, BC runs and
evaluations as the handles of ``dexfactory_sdk.resources``); every error a typed exception
(``dexfactory_sdk.errors``).

``Core`` is what ``Client`` and ``AsyncClient`` share: every method of the API, built from the resource table
(``dexfactory_sdk.table``) and declared here once for both, with its type in each. The two differ only in how
they perform an operation's steps (``dexfactory_sdk._base``): ``Client`` sends them with ``httpx.Client``,
``AsyncClient`` awaits them with ``httpx.AsyncClient``.
"""

from __future__ import annotations

import time
from collections.abc import Coroutine
from pathlib import Path
from typing import Any, ClassVar, Generic, TypedDict, TypeVar, Unpack

import httpx

from dexfactory_sdk import models
from dexfactory_sdk import resources as res
from dexfactory_sdk import table as ops
from dexfactory_sdk._base import Call, Retry, Sleep, Steps, Timeout, params, post, segment, send
from dexfactory_sdk.download import Downloader, DownloadReport
from dexfactory_sdk.errors import ApiError
from dexfactory_sdk.table import BC_RUNS, DATASETS, EVALUATIONS, JOBS, OBJECTS, POLICIES, Op, Resource

T = TypeVar("T")
U = TypeVar("U")
S = TypeVar("S")
HTTP = TypeVar("HTTP", httpx.Client, httpx.AsyncClient)

# A method's type in Client (first) and in AsyncClient (second: a coroutine).
Creating = Op[ops.Create[S, T], ops.Create[S, Coroutine[Any, Any, U]]]
CreatingOnce = Op[ops.CreateOnce[S, T], ops.CreateOnce[S, Coroutine[Any, Any, U]]]
Reading = Op[ops.ById[T], ops.ById[Coroutine[Any, Any, U]]]
Fetching = Op[ops.Fetch[T], ops.Fetch[Coroutine[Any, Any, T]]]
Paging = Op[ops.Listing[res.Paginator[T]], ops.Listing[res.AsyncPaginator[U]]]
PagingByState = Op[ops.ListingByState[res.Paginator[T]], ops.ListingByState[res.AsyncPaginator[U]]]
PagingByStatus = Op[ops.ListingByStatus[res.Paginator[T]], ops.ListingByStatus[res.AsyncPaginator[U]]]
Polling = Op[ops.Waiter[S, T], ops.Waiter[S, Coroutine[Any, Any, U]]]


class ObjectProperties(TypedDict, total=False):
    """What an upload may say of its object (``POST /objects``'s form fields)."""

    name: str
    units: str  # "m", "cm" or "mm"
    density_kg_m3: float
    mass_kg: float
    friction: float
    rgba: tuple[float, float, float, float]


class Core(Generic[HTTP]):
    """:param base_url: the API, e.g. ``http://127.0.0.1:8000``.
    :param api_key: a Bearer API key (``make up`` writes a development key to ``.dexfactory/dev-api-key``).
    :param timeout: seconds for each request (each method's ``timeout=`` overrides it for that call).
    :param retry: when to retry (``Retry(attempts=1)``: never).
    :param http: an ``httpx.Client`` (``httpx.AsyncClient`` for ``AsyncClient``) to send the API calls through
        (its base URL is used as it is).
    :param download_http: the ``httpx.Client`` for dataset files (presigned URLs; no API key is sent there).
    """

    aio: ClassVar[bool]  # AsyncClient: True

    def __init__(
        self,
        base_url: str,
        api_key: str,
        *,
        timeout: float | httpx.Timeout = 30.0,
        retry: Retry | None = None,
        http: HTTP | None = None,
        download_http: httpx.Client | None = None,
        timeout_s: float | None = None,  # the earlier name of ``timeout``
    ) -> None:
        timeout = timeout_s if timeout_s is not None else timeout
        self._owns_http = http is None
        new = httpx.AsyncClient if self.aio else httpx.Client
        self._http: HTTP = http or new(base_url=base_url, timeout=timeout)  # type: ignore[assignment]
        self._timeout = timeout
        self._download_http = download_http
        self._owns_download_http = download_http is None
        self._auth = {"Authorization": f"Bearer {api_key}"}
        self.retry = retry or Retry()

    def _run(self, steps: Steps[T]) -> Any:
        raise NotImplementedError

    def _item(self, row: Resource, data: Any, *, listed: bool = False) -> Any:
        """An answer as its model, or as its row's handle bound to this client."""
        if listed and row.summary is not None:
            return row.summary.model_validate(data)
        handle = row.handles.get(self.aio)
        if handle is None:
            return row.model.model_validate(data)
        item = handle.model_validate(data)
        item._client = self
        return item

    def _pages(self, row: Resource, query: dict[str, Any]) -> Any:
        def page(cursor: str | None) -> Steps[tuple[list[Any], str | None]]:
            response = yield from send(Call("GET", row.path, params={**query, **params(cursor=cursor)}), self.retry)
            body = response.json()
            return [self._item(row, i, listed=True) for i in body["items"]], body.get("next_cursor")

        pages = res.AsyncPaginator if self.aio else res.Paginator
        return pages(lambda cursor: self._run(page(cursor)))

    def _files_http(self, workers: int) -> httpx.Client:
        if self._download_http is None:
            limits = httpx.Limits(max_connections=max(workers, 8), max_keepalive_connections=max(workers, 8))
            self._download_http = httpx.Client(timeout=self._timeout, limits=limits, follow_redirects=True)
        return self._download_http

    def _import(self, source: str, dataset_id: str, timeout: Timeout) -> Steps[models.DatasetManifest]:
        body = models.DatasetImport(source=source, dataset_id=dataset_id)
        response = yield from send(post("/datasets/import", body, timeout=timeout), self.retry)
        return models.DatasetManifest.model_validate(response.json())

    def _upload(self, path: str | Path, properties: dict[str, Any], timeout: Timeout) -> Steps[Any]:
        file = Path(path)
        form = {k: ",".join(map(str, v)) if k == "rgba" else str(v) for k, v in properties.items() if v is not None}
        call = Call("POST", "/objects", files={"file": (file.name, file.read_bytes())}, form=form, repeatable=False,
                    timeout=timeout)  # fmt: skip
        response = yield from send(call, self.retry)
        return self._item(OBJECTS, response.json())

    def _import_object(self, source: str, properties: dict[str, Any], timeout: Timeout) -> Steps[Any]:
        name = properties.pop("name", None)
        body = {"source": source, "name": name, "properties": properties}
        response = yield from send(Call("POST", "/objects/import", body=body, repeatable=False, timeout=timeout),
                                   self.retry)  # fmt: skip
        return self._item(OBJECTS, response.json())

    def _pictures(self, object_id: str, timeout: Timeout) -> Steps[bytes]:
        call = Call("GET", f"/objects/{segment('object', object_id)}/pictures", timeout=timeout)
        response = yield from send(call, self.retry)
        return bytes(response.content)

    def _fit_objects(
        self, objects: list[str] | dict[str, float], axis_spread: float, eps_spread: float, timeout: Timeout
    ) -> Steps[models.ObjectDistributionFit]:
        weights = objects if isinstance(objects, dict) else dict.fromkeys(objects, 1.0)
        body = {"objects": [{"id": k, "weight": w} for k, w in weights.items()],
                "axis_spread": axis_spread, "eps_spread": eps_spread}  # fmt: skip
        response = yield from send(Call("POST", "/objects/fit-distribution", body=body, timeout=timeout), self.retry)
        return models.ObjectDistributionFit.model_validate(response.json())

    def _delete_object(self, object_id: str, timeout: Timeout) -> Steps[None]:
        yield from send(Call("DELETE", f"/objects/{segment('object', object_id)}", timeout=timeout), self.retry)

    # Jobs
    create_job: CreatingOnce[models.GenerationSpec, res.Job, res.AsyncJob] = ops.create(JOBS)
    get_job: Reading[res.Job, res.AsyncJob] = ops.get(JOBS)
    list_jobs: PagingByState[res.Job, res.AsyncJob] = ops.listing(JOBS)
    cancel_job: Reading[res.Job, res.AsyncJob] = ops.cancel(JOBS)
    wait_for_job: Polling[models.Job, res.Job, res.AsyncJob] = ops.wait_for(JOBS)

    # Datasets (download_dataset and import_dataset are each client's own)
    list_datasets: Paging[models.DatasetSummary, models.DatasetSummary] = ops.listing(DATASETS)
    get_dataset: Reading[models.DatasetManifest, models.DatasetManifest] = ops.get(DATASETS)
    dataset_files: Reading[models.DatasetFiles, models.DatasetFiles] = ops.fetch(
        "/files",
        models.DatasetFiles,
        "Each file's path, size, SHA-256 and presigned URL (501 ``NotSupportedError`` from a server whose store "
        "is a local folder).",
        row=DATASETS,
    )
    fit_skill_distribution: Reading[models.SkillDistributionFit, models.SkillDistributionFit] = ops.fetch(
        "/fit-skill-distribution",
        models.SkillDistributionFit,
        "Fit the skill distribution p(z) to a dataset's successful episodes (reads only).",
        row=DATASETS,
        posted=True,
    )

    # Policies (residual RL)
    create_policy: Creating[models.TrainingSpec, res.Policy, res.AsyncPolicy] = ops.create(POLICIES)
    get_policy: Reading[res.Policy, res.AsyncPolicy] = ops.get(POLICIES)
    list_policies: Paging[res.Policy, res.AsyncPolicy] = ops.listing(POLICIES)
    wait_for_policy: Polling[models.Policy, res.Policy, res.AsyncPolicy] = ops.wait_for(POLICIES)

    # BC runs
    create_bc_run: CreatingOnce[models.BCRunSpec, res.BCRun, res.AsyncBCRun] = ops.create(BC_RUNS)
    get_bc_run: Reading[res.BCRun, res.AsyncBCRun] = ops.get(BC_RUNS)
    list_bc_runs: PagingByStatus[res.BCRun, res.AsyncBCRun] = ops.listing(BC_RUNS)
    cancel_bc_run: Reading[res.BCRun, res.AsyncBCRun] = ops.cancel(BC_RUNS)
    wait_for_bc_run: Polling[models.BCRun, res.BCRun, res.AsyncBCRun] = ops.wait_for(BC_RUNS)

    # Evaluations
    create_evaluation: Creating[models.EvaluationSpec, res.Evaluation, res.AsyncEvaluation] = ops.create(EVALUATIONS)
    get_evaluation: Reading[res.Evaluation, res.AsyncEvaluation] = ops.get(EVALUATIONS)
    list_evaluations: Paging[res.Evaluation, res.AsyncEvaluation] = ops.listing(EVALUATIONS)
    cancel_evaluation: Reading[res.Evaluation, res.AsyncEvaluation] = ops.cancel(EVALUATIONS)
    wait_for_evaluation: Polling[models.Evaluation, res.Evaluation, res.AsyncEvaluation] = ops.wait_for(EVALUATIONS)

    # Objects (uploaded with ``upload_object``)
    get_object: Reading[res.Object, res.AsyncObject] = ops.get(OBJECTS)
    list_objects: Paging[res.Object, res.AsyncObject] = ops.listing(OBJECTS)
    wait_for_object: Polling[models.ObjectView, res.Object, res.AsyncObject] = ops.wait_for(OBJECTS)

    # Health
    health: Fetching[models.Health] = ops.fetch("/healthz", models.Health, "``/healthz``: the API is up.")
    readiness: Fetching[models.Readiness] = ops.fetch(
        "/readyz", models.Readiness, "``/readyz``: 503 (``ServiceUnavailableError``) while Redis or the store is down."
    )


class Client(Core[httpx.Client]):
    __doc__ = "The synchronous client.\n\n" + (Core.__doc__ or "")
    aio = False
    _sleep = staticmethod(time.sleep)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._owns_http:
            self._http.close()
        if self._download_http is not None and self._owns_download_http:
            self._download_http.close()

    def _run(self, steps: Steps[T]) -> T:
        try:
            step = next(steps)
            while True:
                step = steps.send(self._perform(step))
        except StopIteration as done:
            return done.value  # type: ignore[no-any-return]

    def _perform(self, step: Call | Sleep) -> Any:
        if isinstance(step, Sleep):
            return self._sleep(step.seconds)
        try:
            return self._http.request(**step.request(self._auth))
        except httpx.TransportError as exc:
            return exc

    def import_dataset(self, source: str, dataset_id: str, *, timeout: Timeout = None) -> models.DatasetManifest:
        """Import a LeRobot v3.0 dataset from ``source`` (see ``POST /datasets/import``)."""
        return self._run(self._import(source, dataset_id, timeout))

    def upload_object(
        self, path: str | Path, *, timeout: Timeout = None, **properties: Unpack[ObjectProperties]
    ) -> res.Object:
        """Upload a mesh or point cloud file to the object library (``POST /objects``); ``.wait()`` on the
        answer waits for its import."""
        return self._run(self._upload(path, dict(properties), timeout))  # type: ignore[no-any-return]

    def import_object(
        self, source: str, *, timeout: Timeout = None, **properties: Unpack[ObjectProperties]
    ) -> res.Object:
        """Add an object from a file in a store (``s3://bucket/…/mug.stl`` or ``local:<path>`` under the
        server's import root; ``POST /objects/import``)."""
        return self._run(self._import_object(source, dict(properties), timeout))  # type: ignore[no-any-return]

    def object_pictures(self, object_id: str, *, timeout: Timeout = None) -> bytes:
        """The PNG of an imported object: its mesh, collision parts and fitted superquadric side by side."""
        return self._run(self._pictures(object_id, timeout))

    def delete_object(self, object_id: str, *, timeout: Timeout = None) -> None:
        """Delete an object from the library (its content stays for the datasets that name it)."""
        self._run(self._delete_object(object_id, timeout))

    def fit_object_distribution(
        self,
        objects: list[str] | dict[str, float],
        *,
        axis_spread: float = 0.1,
        eps_spread: float = 0.1,
        timeout: Timeout = None,
    ) -> models.ObjectDistributionFit:
        """p(φ) around the fitted superquadrics of library objects (ids, or ids → weights): its
        ``object_distribution`` is a job's."""
        return self._run(self._fit_objects(objects, axis_spread, eps_spread, timeout))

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
        return Downloader(
            self._files_http(workers),
            lambda: self.dataset_files(dataset_id),
            Path(target),
            workers=workers,
            retry=self.retry,
            progress=progress,
            sleep=self._sleep,
        ).run()


__all__ = ["ApiError", "Client"]
