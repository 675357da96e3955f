"""The app factory: ``uvicorn --factory services.api.main:create_app`` (settings from ``DEXFACTORY_*``)."""

from __future__ import annotations

import logging
import math
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from dexfactory import __version__
from dexfactory.jobs.idempotency import KeyBusyError, KeyReusedError
from dexfactory.jobs.lifecycle import FactoryBusyError, JobConflictError, JobRejectedError
from dexfactory.jobs.quota import QuotaExceededError
from dexfactory.jobs.record import JobNotFoundError
from dexfactory.jobs.run_service import RunEndedError, RunNotFoundError
from dexfactory.settings import Settings, get_settings
from dexfactory.storage.base import ObjectStore, StorageError
from fastapi import FastAPI, Request, status
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.routing import APIRoute, iter_route_contexts
from redis.exceptions import LockError, RedisError
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.api.api.routes import bc_runs, console, datasets, evaluations, health, jobs, objects, policies
from services.api.context import ServiceContext
from services.api.limits import BodyLimitMiddleware, allowed_methods
from services.api.metrics import MetricsMiddleware
from services.api.models import ErrorMessage
from services.api.openapi_links import add_links

log = logging.getLogger(__name__)
#: A multipart form's fields and boundaries beside its file: what POST /objects may send past max_object_bytes.
UPLOAD_FORM_OVERHEAD_BYTES = 64 * 1024

DESCRIPTION = """Generate datasets of successful, camera-annotated dexterous grasps (MuJoCo Shadow Hand,
superquadric objects) and train the residual policies that generate them.

Authenticate with `Authorization: Bearer <API key>`; each key belongs to a tenant, and a tenant sees only
its own jobs, datasets and policies. Every invalid value is a 422 that names the field and the allowed range.
"""

TAGS = [
    {"name": "jobs", "description": "generation jobs: p(z), p(φ) and a count in; a dataset out"},
    {"name": "datasets", "description": "finalized datasets (LeRobot v3.0 layout) and their files"},
    {"name": "policies", "description": "residual PPO policies the jobs can generate with"},
    {"name": "bc-runs", "description": "vision behaviour-cloning policies trained on a weighted mix of datasets"},
    {"name": "evaluations", "description": "closed-loop evaluations of a policy on listed objects, in Table form"},
    {"name": "health", "description": "liveness, readiness and metrics"},
]

_UNAVAILABLE: dict[int | str, dict[str, Any]] = {
    503: {"model": ErrorMessage, "description": "Redis or the object store is unreachable"}
}


def create_app(settings: Settings | None = None, *, store: ObjectStore | None = None) -> FastAPI:
    """The API. ``store`` overrides the settings' store (tests hand one in)."""
    context = ServiceContext(settings or get_settings(), store)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        yield
        context.close()

    app = FastAPI(
        title="dexfactory",
        version=__version__,
        description=DESCRIPTION,
        openapi_tags=TAGS,
        lifespan=lifespan,
    )
    app.state.context = context
    routers = (jobs, datasets, policies, bc_runs, evaluations, objects, console)
    for router in (module.router for module in routers):
        app.include_router(router, responses=_UNAVAILABLE)
    console.mount(app)  # the web console at /, and /docs and /redoc without a CDN
    app.include_router(health.router)
    app.add_middleware(MetricsMiddleware, metrics=context.metrics)
    app.add_middleware(  # outermost: 413 first; an upload's form may carry a file of max_object_bytes
        BodyLimitMiddleware,
        max_body_bytes=context.settings.max_body_bytes,
        path_limits={"/objects": context.settings.max_object_bytes + UPLOAD_FORM_OVERHEAD_BYTES},
    )

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == status.HTTP_405_METHOD_NOT_ALLOWED:  # Allow: every method of the path, not one route's
            methods = allowed_methods(app.openapi()["paths"], request.url.path)
            if methods is not None:
                exc = StarletteHTTPException(exc.status_code, exc.detail, headers={"Allow": ", ".join(methods)})
        return await http_exception_handler(request, exc)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler, except that an offending NaN or Infinity is echoed as a string: JSON has
        # no such numbers, and the default handler would fail with a 500 trying to write them.
        errors = _finite(jsonable_encoder(exc.errors()))
        unreadable = [e for e in errors if e.get("type") == "json_invalid"]
        if unreadable:  # the contract's 400: no field is wrong, the body is not JSON at all
            where = unreadable[0]["loc"][-1]
            message = f"the body is not readable JSON ({unreadable[0]['ctx']['error']} at character {where})"
            return JSONResponse({"detail": message}, status.HTTP_400_BAD_REQUEST)
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            for error in errors:  # FastAPI read the body as text: say why the object reads as a string
                if tuple(error["loc"]) == ("body",):
                    error["msg"] += "; send the body as JSON with the header Content-Type: application/json"
        return JSONResponse({"detail": errors}, status.HTTP_422_UNPROCESSABLE_CONTENT)

    @app.exception_handler(JobRejectedError)
    async def job_rejected(request: Request, exc: JobRejectedError) -> JSONResponse:
        # Shaped like pydantic's errors: what only the server can check (limits, ownership, reuse) reads as
        # any other invalid value does.
        detail = [{"loc": list(exc.loc), "msg": str(exc), "type": "value_error", "input": _finite(exc.value)}]
        return JSONResponse({"detail": detail}, status.HTTP_422_UNPROCESSABLE_CONTENT)

    @app.exception_handler(KeyReusedError)
    async def key_reused(request: Request, exc: KeyReusedError) -> JSONResponse:
        detail = [{"loc": ["header", "Idempotency-Key"], "msg": str(exc), "type": "value_error", "input": None}]
        return JSONResponse({"detail": detail}, status.HTTP_422_UNPROCESSABLE_CONTENT)

    @app.exception_handler(KeyBusyError)
    async def key_busy(request: Request, exc: KeyBusyError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_409_CONFLICT, headers={"Retry-After": "1"})

    @app.exception_handler(JobConflictError)
    @app.exception_handler(RunEndedError)
    async def conflict(request: Request, exc: JobConflictError | RunEndedError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_409_CONFLICT)

    @app.exception_handler(RunNotFoundError)
    async def run_not_found(request: Request, exc: RunNotFoundError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_404_NOT_FOUND)

    @app.exception_handler(FactoryBusyError)
    @app.exception_handler(QuotaExceededError)
    async def factory_busy(request: Request, exc: FactoryBusyError | QuotaExceededError) -> JSONResponse:
        headers = {"Retry-After": str(exc.retry_after_s)}
        return JSONResponse({"detail": str(exc)}, status.HTTP_429_TOO_MANY_REQUESTS, headers=headers)

    @app.exception_handler(JobNotFoundError)
    async def job_not_found(request: Request, exc: JobNotFoundError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status.HTTP_404_NOT_FOUND)

    @app.exception_handler(StorageError)
    async def storage_unavailable(request: Request, exc: StorageError) -> JSONResponse:
        # What failed where goes to the log; the client hears only that it is worth retrying.
        log.error("%s %s: object store unavailable", request.method, request.url.path, exc_info=exc)
        return JSONResponse({"detail": "object store unavailable; retry later"}, status.HTTP_503_SERVICE_UNAVAILABLE)

    @app.exception_handler(LockError)
    async def job_busy(request: Request, exc: LockError) -> JSONResponse:
        detail = f"the job is being changed by another request or worker right now; retry in a few seconds ({exc})"
        return JSONResponse({"detail": detail}, status.HTTP_409_CONFLICT, headers={"Retry-After": "5"})

    @app.exception_handler(RedisError)
    async def redis_unavailable(request: Request, exc: RedisError) -> JSONResponse:
        log.error("%s %s: Redis unavailable", request.method, request.url.path, exc_info=exc)
        return JSONResponse({"detail": "queue (Redis) unavailable; retry later"}, status.HTTP_503_SERVICE_UNAVAILABLE)

    def openapi() -> dict[str, Any]:  # FastAPI's document, with links from creates and lists to what takes an id
        if app.openapi_schema is None:
            app.openapi_schema = add_links(FastAPI.openapi(app))
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]

    for included in iter_route_contexts(app.routes):  # operation ids are set per route: one that forgot one
        route = included.original_route  # (included routers' routes are reached through their contexts)
        if isinstance(route, APIRoute) and not route.operation_id:
            raise RuntimeError(f"route {route.path} has no operation_id")
    return app


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value
