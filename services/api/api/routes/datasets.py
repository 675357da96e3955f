"""Datasets: the tenant's finalized datasets, their manifests and presigned file URLs."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from datetime import timedelta
from typing import Annotated, Any

from dexfactory.datasets import layout
from dexfactory.datasets.importer import (
    DatasetExistsError,
    DatasetImportError,
    ImportLimits,
)
from dexfactory.datasets.importer import import_dataset as run_import
from dexfactory.datasets.manifest import load_manifest
from dexfactory.datasets.skill_fit import SkillFitError
from dexfactory.datasets.skill_fit import fit_skill_distribution as run_fit
from dexfactory.datasets.spec import DATASET_ID, REJECTED_SUFFIX
from dexfactory.jobs.record import now
from dexfactory.storage.base import ObjectNotFoundError
from dexfactory.storage.local import LocalStore
from fastapi import HTTPException, Path, Query, Response, status

from services.api.api.deps import ContextDep, TenantDep
from services.api.api.json_body import api_router
from services.api.api.rejection import rejected
from services.api.context import ServiceContext
from services.api.models import (
    UNREADABLE_BODY,
    DatasetFile,
    DatasetFiles,
    DatasetImport,
    DatasetList,
    DatasetManifest,
    DatasetSummary,
    ErrorMessage,
    SkillDistributionFit,
)
from services.api.pagination import page
from services.api.sources import source_store

router = api_router(prefix="/datasets", tags=["datasets"], responses={401: {"model": ErrorMessage}})

#: Presigned URLs made at once for one /files request.
PRESIGN_THREADS = 16

DatasetIdPath = Annotated[str, Path(pattern=DATASET_ID, description="the dataset id a job's spec named")]


def tenant_manifest(ctx: ServiceContext, tenant: str, dataset_id: str) -> dict[str, Any]:
    """The tenant's dataset's manifest; 404 when the tenant has no such dataset (the console's routes too)."""
    manifest = load_manifest(ctx.store, layout.tenant_dataset_id(tenant, dataset_id))
    if manifest is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no dataset {dataset_id!r}")
    return manifest


@router.get("", operation_id="list_datasets", summary="List datasets")
def list_datasets(
    tenant: TenantDep,
    ctx: ContextDep,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    cursor: Annotated[str | None, Query(pattern=DATASET_ID, description="next_cursor of the previous page")] = None,
) -> DatasetList:
    """The tenant's datasets, by id."""

    def load(dataset_id: str) -> DatasetSummary | None:
        try:
            marker = ctx.store.get_json(layout.tenant_marker_key(tenant, "datasets", dataset_id))
        except ObjectNotFoundError:
            return None
        return DatasetSummary.model_validate(marker)

    items, next_cursor = page(ctx.store, tenant, "datasets", limit=limit, cursor=cursor, load=load, newest_first=False)
    return DatasetList(items=items, next_cursor=next_cursor)


@router.get(
    "/{dataset_id}",
    operation_id="get_dataset",
    summary="Get a dataset's manifest",
    responses={404: {"model": ErrorMessage}},
)
def get_dataset(dataset_id: DatasetIdPath, tenant: TenantDep, ctx: ContextDep) -> DatasetManifest:
    manifest = tenant_manifest(ctx, tenant, dataset_id)
    return DatasetManifest.model_validate({**manifest, "dataset_id": dataset_id})


@router.get(
    "/{dataset_id}/files",
    operation_id="list_dataset_files",
    summary="Presigned download URLs of a dataset's files",
    responses={
        404: {"model": ErrorMessage},
        501: {"model": ErrorMessage, "description": "this server's store is a local folder: it has no download URLs"},
    },
)
def list_dataset_files(dataset_id: DatasetIdPath, tenant: TenantDep, ctx: ContextDep) -> DatasetFiles:
    """Every file of the dataset (LeRobot v3.0 layout and ``manifest.json``) with a URL that needs no
    credentials until ``expires_at``. The manifest's SHA-256s let a client check what it downloaded.

    Only an S3 store has such URLs; a server whose store is a local folder answers 501 (its files are on the
    server's disk: read them there, e.g. ``dexfactory.datasets.open``)."""
    if isinstance(ctx.store, LocalStore):  # its "URLs" would be file:// paths on the server's disk
        raise HTTPException(
            status.HTTP_501_NOT_IMPLEMENTED,
            "this server keeps its datasets in a local folder, which has no download URLs; "
            "run it with an s3:// store_uri to download over HTTP",
        )
    manifest = tenant_manifest(ctx, tenant, dataset_id)
    prefix = layout.dataset_prefix(layout.tenant_dataset_id(tenant, dataset_id))
    expires = timedelta(seconds=ctx.settings.presign_expiry_s)
    expires_at = now() + expires
    listed = sorted(manifest["files"].items())
    manifest_key = prefix + layout.MANIFEST_PATH
    # Each presign costs the store a round trip: run them side by side, not one after another.
    with ThreadPoolExecutor(max_workers=PRESIGN_THREADS) as pool:
        urls = list(
            pool.map(
                lambda path: ctx.presigner.presign_get(prefix + path, expires, check_exists=False),
                [p for p, _ in listed],
            )
        )
        manifest_size = pool.submit(ctx.store.size, manifest_key)
        manifest_url = pool.submit(ctx.presigner.presign_get, manifest_key, expires)
        files = [
            DatasetFile(path=path, size=info["size"], sha256=info["sha256"], url=url)
            for (path, info), url in zip(listed, urls, strict=True)
        ]
        files.append(DatasetFile(path=layout.MANIFEST_PATH, size=manifest_size.result(), url=manifest_url.result()))
    return DatasetFiles(dataset_id=dataset_id, expires_at=expires_at, files=files)


@router.post(
    "/import",
    operation_id="import_dataset",
    summary="Import demonstrations (LeRobot v3.0) as a dataset",
    status_code=status.HTTP_201_CREATED,
    responses={**UNREADABLE_BODY, 409: {"model": ErrorMessage, "description": "the tenant has a dataset of that id"}},
)
def import_dataset(body: DatasetImport, tenant: TenantDep, ctx: ContextDep, response: Response) -> DatasetManifest:
    """Copy demonstrations recorded elsewhere (``s3://`` prefix, or ``local:<path>`` under the server's import
    root) under the tenant's datasets, so ``GET /datasets`` lists them and ``POST /bc-runs`` mixes them.

    A source that lacks what BC needs (``meta/info.json`` v3.0 with ``action``, ``observation.state``,
    ``observation.contacts`` and a video ``observation.images.<camera>``; data, video, episode and stats
    files) is a 422 listing every missing thing. Synchronous: bounded by ``import_max_files`` and
    ``import_max_bytes``."""
    if body.dataset_id.endswith(REJECTED_SUFFIX):
        message = f"dataset ids ending in {REJECTED_SUFFIX!r} are reserved for rejected episodes: pick another id"
        raise rejected(("body", "dataset_id"), [message], body.dataset_id)
    limits = ImportLimits(ctx.settings.import_max_files, ctx.settings.import_max_bytes)
    try:
        source = source_store(ctx, body.source)
        manifest = run_import(source, ctx.store, tenant, body.dataset_id, source_uri=body.source, limits=limits)
    except DatasetExistsError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except DatasetImportError as exc:
        raise rejected(("body", "source"), exc.problems, body.source) from None
    response.headers["Location"] = f"/datasets/{body.dataset_id}"
    return DatasetManifest.model_validate({**manifest, "dataset_id": body.dataset_id})


@router.post(
    "/{dataset_id}/fit-skill-distribution",
    operation_id="fit_skill_distribution",
    summary="Fit p(z) to a dataset's wrist trajectories",
    responses={404: {"model": ErrorMessage}},
)
def fit_skill_distribution(dataset_id: DatasetIdPath, tenant: TenantDep, ctx: ContextDep) -> SkillDistributionFit:
    """The approach-direction distribution of the dataset's demonstrations, as a ``skill_distribution`` a job
    spec takes: per episode, the wrist's displacement up to first contact gives elevation and azimuth; each
    is fitted normal (uniform where clearly flat) within ``SkillParams``' bounds. Reads the frames, never our
    metadata, so imported demonstrations fit too."""
    tenant_manifest(ctx, tenant, dataset_id)
    try:
        fit = run_fit(ctx.store, layout.dataset_prefix(layout.tenant_dataset_id(tenant, dataset_id)))
    except SkillFitError as exc:  # a 422 shaped like pydantic's, naming the dataset
        raise rejected(("path", "dataset_id"), [str(exc)], dataset_id) from None
    return SkillDistributionFit.model_validate({**fit.to_json(), "dataset_id": dataset_id})
