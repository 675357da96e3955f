"""The tenant's object library: upload a mesh or a point cloud, see what the factory made of it, delete it.

``POST /objects`` takes a multipart form (a browser's or ``curl -F file=@mug.stl -F units=mm``). The API reads
and checks the file at once (format, size, finite coordinates, graspable extents, a closed solid or a cloud
dense enough to fit), so a bad file is a 4xx naming what was measured; the file is stored by its SHA-256, then
the ``queued`` record and its import on ``sim`` are made together (``RunService``). The sim worker builds the
model and pictures (``dexfactory.objects.import_object``). ``POST /objects/import`` does the same with a file
read from a store (``services.api.sources``). Deleting an object removes its record only: its content stays
where the datasets and policies that name it find it. ``POST /objects/fit-distribution`` turns objects into a
p(φ) of superquadrics around their fitted ones.
"""

from __future__ import annotations

import hashlib
from pathlib import PurePosixPath
from typing import Annotated

from dexfactory.datasets import layout
from dexfactory.datasets.importer import DatasetImportError
from dexfactory.distributions import MixtureComponent, SuperquadricMixture
from dexfactory.jobs.lifecycle import JobConflictError
from dexfactory.jobs.queue import object_task_id
from dexfactory.jobs.record import now
from dexfactory.jobs.run_service import RunType
from dexfactory.objects.collision_model import DecompositionSettings
from dexfactory.objects.object_file import ObjectFileError, ObjectTooLargeError, Units, read_object_file
from dexfactory.objects.record import (
    OBJECT_ID,
    OBJECTS,
    DistributionFitRequest,
    FittedObject,
    ObjectProperties,
    ObjectRecord,
    ObjectSource,
    ObjectView,
)  # fmt: skip
from dexfactory.objects.repair import MeshRepairError, repair_mesh
from dexfactory.objects.superquadric_fit import MIN_POINTS
from dexfactory.runs import ACTIVE
from dexfactory.storage.base import ObjectNotFoundError
from fastapi import File, Form, HTTPException, Path, Query, Response, UploadFile, status
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from services.api.api.deps import ContextDep, TenantDep
from services.api.api.json_body import api_router
from services.api.api.rejection import rejected
from services.api.context import ServiceContext
from services.api.models import UNREADABLE_BODY, ErrorMessage, ObjectDistributionFit, ObjectList
from services.api.pagination import page
from services.api.sources import source_file

router = api_router(prefix="/objects", tags=["objects"], responses={401: {"model": ErrorMessage}})
#: What making an object may answer besides its 202, by form or from a store.
CREATE_RESPONSES: dict[int | str, dict[str, object]] = {
    413: {"model": ErrorMessage, "description": "the file is larger than max_object_bytes, or has too many faces"},
    429: {"model": ErrorMessage, "description": "too many of your objects are being imported"},
}

OBJECT = RunType(
    kind=OBJECTS,
    noun="object",
    task_id=object_task_id,
    submit=lambda queue, object_id: queue.submit_object(object_id),
    quota=("objects are being imported", "max_object_imports_per_tenant"),
)

ObjectIdPath = Annotated[str, Path(pattern=OBJECT_ID, description="an object id, as POST /objects returned it")]


def _view(record: ObjectRecord) -> ObjectView:
    return ObjectView.model_validate(record.model_dump(include=set(ObjectView.model_fields)))


def _checked(data: bytes, filename: str, name: str, properties: ObjectProperties) -> str:
    """The file's kind ("mesh", "point_cloud") once it is readable and can be built; a 4xx saying why not."""
    try:
        source = read_object_file(data, filename, properties.units)
        if source.mesh is not None:
            repair_mesh(source.mesh, name)
        elif source.points is not None and len(source.points) < MIN_POINTS:
            raise ObjectFileError(
                f"{filename!r} has {len(source.points)} points, too few to fit a superquadric (at least {MIN_POINTS})"
            )
    except ObjectTooLargeError as error:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, str(error)) from error
    except (ObjectFileError, MeshRepairError) as error:
        raise rejected(("body", "file"), str(error), filename) from error
    return source.kind


@router.post(
    "",
    operation_id="create_object",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Upload an object (a mesh or a point cloud)",
    responses=CREATE_RESPONSES,
)
def create_object(
    tenant: TenantDep,
    ctx: ContextDep,
    response: Response,
    file: Annotated[UploadFile, File(description="OBJ, STL, PLY, GLB/glTF or OFF mesh; PLY, NPY or NPZ point cloud")],
    name: Annotated[str | None, Form(max_length=120, description="a label; default: the file's name")] = None,
    units: Annotated[Units, Form(description="the unit of the file's coordinates")] = Units.m,
    density_kg_m3: Annotated[float | None, Form(description="kg/m³ (or give mass_kg)")] = None,
    mass_kg: Annotated[float | None, Form(description="kg (sets the density from the volume)")] = None,
    friction: Annotated[float, Form(description="sliding friction against the hand")] = 1.0,
    rgba: Annotated[str | None, Form(description="colour as 'r,g,b,a', each 0–1")] = None,
) -> ObjectView:
    """Check the file, store it and queue its import; ``Location`` is the object's URL: poll it until it has
    ``succeeded`` (with its sizes, mass, repairs, collision parts and fitted superquadric) or ``failed``."""
    filename = PurePosixPath(file.filename or "").name
    if not filename:
        raise rejected(("body", "file"), "the upload has no file name; its extension names its format", None)
    try:
        colour = tuple(float(c) for c in rgba.split(",")) if rgba else None
        if colour is not None and len(colour) != 4:
            raise ValueError(f"{len(colour)} numbers given")
        properties = ObjectProperties.model_validate(
            {"units": units, "density_kg_m3": density_kg_m3, "mass_kg": mass_kg, "friction": friction, "rgba": colour},
            strict=False,
        )
    except ValidationError as error:
        errors = [{**e, "loc": ("body", *e["loc"])} for e in error.errors(include_url=False, include_context=False)]
        raise RequestValidationError(errors) from error
    except ValueError as error:  # a colour that is not numbers
        raise rejected(("body", "rgba"), f"rgba must be four numbers 'r,g,b,a', each 0–1 ({error})", rgba) from error
    data = file.file.read(ctx.settings.max_object_bytes + 1)
    return _create(ctx, tenant, response, filename, data, properties, name)


def _too_large(ctx: ServiceContext, filename: str) -> HTTPException:
    limit = ctx.settings.max_object_bytes
    message = f"{filename!r} is larger than this server's limit of {limit} bytes (max_object_bytes)"
    return HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, message)


def _create(
    ctx: ServiceContext, tenant: str, response: Response, filename: str, data: bytes, properties: ObjectProperties,
    name: str | None,
) -> ObjectView:  # fmt: skip
    """Check the file, store its content by SHA-256, make the record and queue the import."""
    if len(data) > ctx.settings.max_object_bytes:
        raise _too_large(ctx, filename)
    label = name or PurePosixPath(filename).stem
    kind = _checked(data, filename, label, properties)
    sha = hashlib.sha256(data).hexdigest()
    fmt = filename.rsplit(".", 1)[-1].lower()
    source_key = layout.object_source_key(sha, fmt)
    if not ctx.store.exists(source_key):  # content first: a record never names content that is not there
        ctx.store.put_bytes(source_key, data)
    model_id = properties.model_id(DecompositionSettings())

    def new_record(object_id: str) -> ObjectRecord:
        return ObjectRecord(
            object_id=object_id, tenant=tenant, name=label, filename=filename, format=fmt, kind=kind,
            content_sha256=sha, size_bytes=len(data), properties=properties, status="queued", created_at=now(),
            model_id=model_id, source_key=source_key, model_key=layout.object_model_key(sha, model_id),
            pictures_key=layout.object_pictures_key(sha, model_id),
        )  # fmt: skip

    record, _ = ctx.runs(OBJECT).create(tenant, new_record)
    response.headers["Location"] = f"/objects/{record.object_id}"
    return _view(record)


@router.post(
    "/import",
    operation_id="import_object",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Add an object from a file in a store (s3://… or local:…)",
    responses={**UNREADABLE_BODY, **CREATE_RESPONSES},
)
def import_object(body: ObjectSource, tenant: TenantDep, ctx: ContextDep, response: Response) -> ObjectView:
    """As ``POST /objects``, the file read from ``source``: an S3 key read with the server's credentials
    (never the factory's own store), or ``local:<path>`` under the server's import root."""
    try:
        store, key = source_file(ctx, body.source)
        if store.size(key) > ctx.settings.max_object_bytes:
            raise _too_large(ctx, key)
        data = store.get_bytes(key)
    except DatasetImportError as error:
        raise rejected(("body", "source"), error.problems, body.source) from error
    except ObjectNotFoundError as error:
        raise rejected(("body", "source"), f"source {body.source}: no such file", body.source) from error
    except ValueError as error:  # a bucket or key no store can have
        raise rejected(("body", "source"), f"source {body.source}: {error}", body.source) from error
    return _create(ctx, tenant, response, key, data, body.properties, body.name)


@router.post(
    "/fit-distribution",
    operation_id="fit_object_distribution",
    summary="Fit p(φ) to library objects: superquadrics drawn around their fitted ones",
    responses=UNREADABLE_BODY,
)
def fit_object_distribution(
    request: DistributionFitRequest, tenant: TenantDep, ctx: ContextDep
) -> ObjectDistributionFit:
    """A mixture with one component per object (its fitted superquadric and weight), spread as asked: give it
    as a job's ``object_distribution`` to generate shapes like the tenant's objects. Reads only."""
    components, fitted = [], []
    for i, ref in enumerate(request.objects):
        record = ctx.runs(OBJECT).owned(tenant, ref.id)
        if record is None or record.results is None:
            problem = f"no object {ref.id!r}" if record is None else f"object {ref.id!r} is {record.status}"
            raise rejected(("body", "objects", i, "id"), f"{problem}: give an imported object of yours", ref.id)
        sq = record.results.superquadric
        components.append(MixtureComponent.model_validate({**sq.shape, "weight": ref.weight}))
        fitted.append(FittedObject(object_id=record.object_id, name=record.name, superquadric=sq))
    mixture = SuperquadricMixture(
        kind="mixture", components=components, axis_spread=request.axis_spread, eps_spread=request.eps_spread
    )
    return ObjectDistributionFit(object_distribution=mixture, objects=fitted)


@router.get("", operation_id="list_objects", summary="List your objects")
def list_objects(
    tenant: TenantDep,
    ctx: ContextDep,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    cursor: Annotated[str | None, Query(pattern=OBJECT_ID, description="next_cursor of the previous page")] = None,
) -> ObjectList:
    """The tenant's objects, newest first."""

    def load(object_id: str) -> ObjectView | None:
        record = ctx.runs(OBJECT).owned(tenant, object_id)
        return _view(record) if record is not None else None

    items, next_cursor = page(ctx.store, tenant, OBJECTS.folder, limit=limit, cursor=cursor, load=load)
    return ObjectList(items=items, next_cursor=next_cursor)


@router.get(
    "/{object_id}",
    operation_id="get_object",
    summary="Get an object and what its import made",
    responses={404: {"model": ErrorMessage}},
)
def get_object(object_id: ObjectIdPath, tenant: TenantDep, ctx: ContextDep) -> ObjectView:
    return _view(ctx.runs(OBJECT).get(tenant, object_id))


@router.get(
    "/{object_id}/pictures",
    operation_id="get_object_pictures",
    summary="The object's mesh, collision parts and fitted superquadric, side by side (PNG)",
    response_class=Response,
    responses={
        200: {"content": {"image/png": {}}, "description": "a PNG, three panels side by side"},
        404: {"model": ErrorMessage, "description": "no such object, or its import has not succeeded"},
    },
)
def get_object_pictures(object_id: ObjectIdPath, tenant: TenantDep, ctx: ContextDep) -> Response:
    record = ctx.runs(OBJECT).get(tenant, object_id)
    if record.status != "succeeded":
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"object {object_id} is {record.status}: no pictures yet")
    return Response(ctx.store.get_bytes(record.pictures_key), media_type="image/png")


@router.delete(
    "/{object_id}",
    operation_id="delete_object",
    status_code=status.HTTP_204_NO_CONTENT,
    summary="Delete an object from your library",
    responses={404: {"model": ErrorMessage}, 409: {"model": ErrorMessage, "description": "it is being imported"}},
)
def delete_object(object_id: ObjectIdPath, tenant: TenantDep, ctx: ContextDep) -> Response:
    """The record goes; the content (file, model) stays for the datasets and policies that name it."""
    record = ctx.runs(OBJECT).get(tenant, object_id)
    if record.status in ACTIVE:
        raise JobConflictError(f"object {object_id} is {record.status}: delete it once its import has ended")
    ctx.store.delete(layout.tenant_marker_key(tenant, OBJECTS.folder, object_id))
    ctx.store.delete(OBJECTS.key(object_id))
    return Response(status_code=status.HTTP_204_NO_CONTENT)
