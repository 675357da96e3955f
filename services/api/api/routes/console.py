"""The web console at ``/`` (static files under ``services/api/console/``), ``/docs`` and ``/redoc`` served
offline, and the few routes the console needs beyond the API's own: a server-rendered preview of shapes
sampled from p(φ), a dataset's files and episodes over the API (a local store has no presigned URLs), and
every attempt of the jobs that wrote a dataset (where the skill succeeds in shape space).

Nothing here imports the simulator: the preview is drawn with numpy and Pillow from the superquadric's
parametric surface."""

from __future__ import annotations

import io
import logging
import mimetypes
from functools import cache
from importlib.resources import files
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import pyarrow.parquet as pq
from dexfactory.bc.evaluation_record import EVALUATION_ID, read_evaluation
from dexfactory.datasets import layout
from dexfactory.distributions import ObjectDistribution
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.storage.base import ObjectNotFoundError
from fastapi import FastAPI, HTTPException, Request, Response, status
from fastapi import Path as PathParam
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles
from numpy.typing import NDArray
from PIL import Image, ImageDraw
from pydantic import BaseModel, ConfigDict, Field
from starlette.routing import Route

from services.api.api.deps import ContextDep, TenantDep
from services.api.api.json_body import api_router
from services.api.api.routes.datasets import DatasetIdPath, tenant_manifest
from services.api.models import UNREADABLE_BODY, ErrorMessage

log = logging.getLogger(__name__)

CONSOLE_DIR = Path(__file__).resolve().parents[2] / "console"
#: Swagger UI and ReDoc's bundles, from the pinned ``fastapi-offline`` package (MIT): no CDN at run time.
DOCS_ASSETS_URL = "/docs-assets"
CONSOLE_ASSETS_URL = "/console"

router = api_router(responses={401: {"model": ErrorMessage}})

#: Largest tile and count a preview may ask for: it is drawn on the API's own CPU.
MAX_PREVIEW_SHAPES = 12
#: Largest file the API hands over itself (bigger ones: presigned URLs of an S3 store).
MAX_CONTENT_BYTES = 256 * 2**20


class ShapePreviewRequest(BaseModel):
    """Shapes to draw: ``count`` draws of p(φ) with ``seed``."""

    model_config = ConfigDict(extra="forbid", strict=True)  # no coercion: the schema's types, as the specs

    object_distribution: ObjectDistribution = ObjectDistribution()
    count: int = Field(6, ge=1, le=MAX_PREVIEW_SHAPES)
    seed: int = Field(0, ge=0, le=2**32 - 1)
    tile_px: int = Field(160, ge=64, le=320, description="side of each shape's square tile, pixels")


@router.post(
    "/previews/shapes",
    operation_id="preview_shapes",
    tags=["jobs"],
    summary="Draw shapes sampled from p(φ)",
    responses={
        **UNREADABLE_BODY,
        200: {"content": {"image/png": {}}, "description": "a PNG grid of the sampled superquadrics"},
    },
    response_class=Response,
)
def preview_shapes(body: ShapePreviewRequest, tenant: TenantDep) -> Response:
    """A PNG of ``count`` superquadrics drawn from ``object_distribution`` (the ``object_distribution`` of a
    job spec), shaded, all at one scale (the tile is 24 cm across), each labelled with its φ. Draws
    with numpy's generator seeded by ``seed``, so the same body gives the same picture; a job draws its own
    shapes from its own seed."""
    shapes = body.object_distribution.sample(np.random.default_rng(body.seed), body.count)
    return Response(content=shapes_png(shapes, body.tile_px), media_type="image/png")


def shapes_png(shapes: list[ShapeParams], tile_px: int = 160, columns: int = 3) -> bytes:
    """The shapes side by side (``columns`` per row), PNG-encoded."""
    columns = min(columns, len(shapes))
    rows = -(-len(shapes) // columns)
    sheet = Image.new("RGB", (columns * tile_px, rows * tile_px), (246, 247, 249))
    for i, shape in enumerate(shapes):
        sheet.paste(_shape_tile(shape, tile_px), ((i % columns) * tile_px, (i // columns) * tile_px))
    out = io.BytesIO()
    sheet.save(out, format="PNG")
    return out.getvalue()


#: View direction: 30° above the horizon, 35° around the object's z; x right, z up on the tile.
_ELEVATION, _AZIMUTH = np.radians(30.0), np.radians(35.0)
_LIGHT = np.array([-0.4, -0.5, 0.77]) / np.linalg.norm([-0.4, -0.5, 0.77])
_TILE_HALF_M = 0.12


def _view_rotation() -> NDArray[np.float64]:
    ca, sa, ce, se = np.cos(_AZIMUTH), np.sin(_AZIMUTH), np.cos(_ELEVATION), np.sin(_ELEVATION)
    yaw = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, ce, -se], [0.0, se, ce]])  # tilts +z toward the viewer
    rotation: NDArray[np.float64] = pitch @ yaw
    return rotation


def _shape_tile(shape: ShapeParams, px: int, n_lat: int = 28, n_lon: int = 48) -> Image.Image:
    """One superquadric, orthographic, painter's algorithm over the parametric quads, Lambert shading."""
    eta = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    omega = np.linspace(-np.pi, np.pi, n_lon + 1)
    points, normals = shape.surface(*np.meshgrid(eta, omega, indexing="ij"))
    rot = _view_rotation()
    # Camera frame: x right, y into the screen (depth), z up.
    p = points @ rot.T
    n = normals @ rot.T
    quads = np.stack([p[:-1, :-1], p[:-1, 1:], p[1:, 1:], p[1:, :-1]], axis=2).reshape(-1, 4, 3)
    quad_normals = (n[:-1, :-1] + n[:-1, 1:] + n[1:, 1:] + n[1:, :-1]).reshape(-1, 3)
    quad_normals /= np.maximum(np.linalg.norm(quad_normals, axis=1, keepdims=True), 1e-12)
    facing = quad_normals[:, 1] < 0.05  # the viewer looks along +y
    quads, quad_normals = quads[facing], quad_normals[facing]
    order = np.argsort(-quads[:, :, 1].mean(axis=1))  # far first
    light = _LIGHT @ rot.T
    shade = 0.25 + 0.75 * np.clip(quad_normals @ light, 0.0, 1.0)
    scale = (px / 2) / _TILE_HALF_M
    centre = np.array([px / 2, px * 0.52])
    img = Image.new("RGB", (px, px), (246, 247, 249))
    draw = ImageDraw.Draw(img)
    base = np.array([64, 120, 200])
    for k in order:
        xy = centre + np.stack([quads[k, :, 0], -quads[k, :, 2]], axis=1) * scale
        colour = tuple(int(c) for c in np.clip(base * shade[k] + 20, 0, 255))
        draw.polygon([tuple(v) for v in xy.tolist()], fill=colour, outline=colour)
    label = (
        f"{shape.a1 * 100:.1f}x{shape.a2 * 100:.1f}x{shape.a3 * 100:.1f} cm\ne1={shape.eps1:.2f} e2={shape.eps2:.2f}"
    )
    draw.multiline_text((4, 3), label, fill=(30, 30, 30), spacing=1)
    draw.rectangle((0, 0, px - 1, px - 1), outline=(210, 214, 220))
    return img


def _prefix(tenant: str, dataset_id: str) -> str:
    return layout.dataset_prefix(layout.tenant_dataset_id(tenant, dataset_id))


@router.get(
    "/datasets/{dataset_id}/content/{path:path}",
    operation_id="get_dataset_file",
    tags=["datasets"],
    summary="One file of a dataset",
    response_class=Response,
    responses={
        200: {"content": {"application/octet-stream": {}, "video/mp4": {}}, "description": "the file's bytes"},
        404: {"model": ErrorMessage},
        413: {"model": ErrorMessage, "description": "larger than the API hands over itself"},
    },
)
def get_dataset_file(dataset_id: DatasetIdPath, path: str, tenant: TenantDep, ctx: ContextDep) -> Response:
    """A file the dataset's manifest lists (or ``manifest.json``), through the API with the caller's key:
    what a browser plays an episode's MP4 from, whatever the store. Up to 256 MiB; a bigger file is a 413
    (download it from ``GET /datasets/{dataset_id}/files``' presigned URLs)."""
    manifest = tenant_manifest(ctx, tenant, dataset_id)
    if path != layout.MANIFEST_PATH and path not in manifest["files"]:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"dataset {dataset_id!r} has no file {path!r}")
    key = _prefix(tenant, dataset_id) + path
    if ctx.store.size(key) > MAX_CONTENT_BYTES:
        raise HTTPException(
            status.HTTP_413_CONTENT_TOO_LARGE,
            f"{path} is over {MAX_CONTENT_BYTES >> 20} MiB: download it from GET /datasets/{dataset_id}/files",
        )
    media_type = "video/mp4" if path.endswith(".mp4") else mimetypes.guess_type(path)[0] or "application/octet-stream"
    return Response(content=ctx.store.get_bytes(key), media_type=media_type)


@router.get(
    "/datasets/{dataset_id}/episodes",
    operation_id="list_dataset_episodes",
    tags=["datasets"],
    summary="A dataset's episodes: LeRobot's index and ours",
    responses={404: {"model": ErrorMessage}},
)
def list_dataset_episodes(dataset_id: DatasetIdPath, tenant: TenantDep, ctx: ContextDep) -> list[dict[str, Any]]:
    """One row per episode, by ``episode_index``: ``meta/episodes`` (length, video file and time span per
    camera) joined with ``meta/dexfactory/episodes-*`` (shape φ, skill z, seed, verdict), nested fields
    flattened with dots (``shape.eps1``, ``videos/observation.images.left/from_timestamp``)."""
    manifest = tenant_manifest(ctx, tenant, dataset_id)
    prefix = _prefix(tenant, dataset_id)
    rows: dict[int, dict[str, Any]] = {}
    for path in sorted(manifest["files"]):
        if path.startswith("meta/episodes/") or path.startswith("meta/dexfactory/episodes-"):
            table = pq.read_table(io.BytesIO(ctx.store.get_bytes(prefix + path)))
            for row in table.to_pylist():
                rows.setdefault(int(row["episode_index"]), {}).update(_json_safe(row))
    return [rows[k] for k in sorted(rows)]


@router.get(
    "/datasets/{dataset_id}/attempts",
    operation_id="list_dataset_attempts",
    tags=["datasets"],
    summary="Every attempt of the jobs that wrote a dataset, accepted or not",
    responses={404: {"model": ErrorMessage}},
)
def list_dataset_attempts(dataset_id: DatasetIdPath, tenant: TenantDep, ctx: ContextDep) -> list[dict[str, Any]]:
    """What the success-vs-shape plot is drawn from: each rollout's job, slot, attempt, shape φ, skill z,
    seed, success and reason, from the shard records of the dataset's jobs (rejected attempts included,
    whether or not the job kept their episodes)."""
    manifest = tenant_manifest(ctx, tenant, dataset_id)
    attempts: list[dict[str, Any]] = []
    for job in manifest["jobs"]:
        job_id = job["job_id"]
        for key in ctx.store.list(f"{layout.job_prefix(job_id)}shards/"):
            if not key.endswith("/shard.json"):
                continue
            try:
                record = ctx.store.get_json(key)
            except ObjectNotFoundError:
                continue
            attempts.extend({"job_id": job_id, **a} for a in record.get("attempts", []))
    return attempts


@router.get(
    "/evaluations/{evaluation_id}/strips/{object_index}",
    operation_id="get_evaluation_strip",
    tags=["evaluations"],
    summary="An evaluated object's strip of frames",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}, "description": "a PNG"}, 404: {"model": ErrorMessage}},
)
def get_evaluation_strip(
    evaluation_id: Annotated[str, PathParam(pattern=EVALUATION_ID, description="an evaluation id")],
    object_index: Annotated[int, PathParam(ge=0, description="the object's index in results.objects")],
    tenant: TenantDep,
    ctx: ContextDep,
) -> Response:
    """The first and last frames of an object's first trials (``results.objects[i].strip``), as a PNG."""
    record = read_evaluation(ctx.store, evaluation_id)
    if record is None or record.tenant != tenant:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no evaluation {evaluation_id!r}")
    objects = record.results.objects if record.results is not None else []
    key = objects[object_index].strip if object_index < len(objects) else None
    if key is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"evaluation {evaluation_id!r} has no strip {object_index}")
    try:
        return Response(content=ctx.store.get_bytes(key), media_type="image/png")
    except ObjectNotFoundError:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"the strip of object {object_index} is gone") from None


def _json_safe(row: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in row.items():
        if isinstance(value, float) and not np.isfinite(value):
            value = None
        elif isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out


@cache
def _docs_assets() -> Path | None:
    """The folder of Swagger UI's and ReDoc's files, or None where ``fastapi-offline`` is not installed."""
    try:
        return Path(str(files("fastapi_offline") / "static"))
    except ModuleNotFoundError:
        return None


#: What the console and the docs pages may load: this server's files alone (plus the blobs the console makes
#: of PNGs and videos it fetched with the key). The browser refuses anything else, such as the Redocly logo
#: that ReDoc's bundle would load from its CDN.
CONTENT_SECURITY_POLICY = (
    "default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; media-src 'self' blob:; worker-src 'self' blob:; connect-src 'self'; "
    "font-src 'self' data:; object-src 'none'; base-uri 'self'; frame-ancestors 'none'"
)
_PAGE_HEADERS = {"Content-Security-Policy": CONTENT_SECURITY_POLICY, "Cache-Control": "no-cache"}


def _local_only(page: HTMLResponse) -> HTMLResponse:
    page.headers.update(_PAGE_HEADERS)
    return page


def mount(app: FastAPI) -> None:
    """The console at ``/`` and its assets; ``/docs`` and ``/redoc`` on local copies of Swagger UI and ReDoc
    (FastAPI's own pages load them from a CDN), replacing FastAPI's."""

    async def console_page(request: Request) -> FileResponse:
        return FileResponse(CONSOLE_DIR / "index.html", headers=_PAGE_HEADERS)

    app.mount(CONSOLE_ASSETS_URL, StaticFiles(directory=CONSOLE_DIR), name="console")
    app.add_route("/", console_page, include_in_schema=False)
    assets = _docs_assets()
    if assets is None:
        log.warning("fastapi-offline is not installed: /docs and /redoc load Swagger UI and ReDoc from a CDN")
        return
    replaced = {app.docs_url, app.redoc_url, app.swagger_ui_oauth2_redirect_url}
    app.router.routes[:] = [r for r in app.router.routes if not (isinstance(r, Route) and r.path in replaced)]
    app.mount(DOCS_ASSETS_URL, StaticFiles(directory=assets), name="docs-assets")
    openapi_url = app.openapi_url or "/openapi.json"
    oauth2_url = app.swagger_ui_oauth2_redirect_url or "/docs/oauth2-redirect"

    async def swagger_page(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return _local_only(
            get_swagger_ui_html(
                openapi_url=root + openapi_url,
                title=f"{app.title} - Swagger UI",
                oauth2_redirect_url=root + oauth2_url,
                swagger_js_url=f"{root}{DOCS_ASSETS_URL}/swagger-ui-bundle.js",
                swagger_css_url=f"{root}{DOCS_ASSETS_URL}/swagger-ui.css",
                swagger_favicon_url=f"{root}{DOCS_ASSETS_URL}/favicon.png",
                # no validator badge: Swagger UI would fetch it from its online validator
                swagger_ui_parameters={**(app.swagger_ui_parameters or {}), "validatorUrl": None},
            )
        )

    async def swagger_redirect(request: Request) -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    async def redoc_page(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return _local_only(
            get_redoc_html(
                openapi_url=root + openapi_url,
                title=f"{app.title} - ReDoc",
                redoc_js_url=f"{root}{DOCS_ASSETS_URL}/redoc.standalone.js",
                redoc_favicon_url=f"{root}{DOCS_ASSETS_URL}/favicon.png",
                with_google_fonts=False,
            )
        )

    app.add_route("/docs", swagger_page, include_in_schema=False)
    app.add_route(oauth2_url, swagger_redirect, include_in_schema=False)
    app.add_route("/redoc", redoc_page, include_in_schema=False)
