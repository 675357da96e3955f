"""Liveness and readiness (Redis and the object store reachable), no API key needed; Prometheus metrics
behind their own token (off while ``metrics_token`` is unset).

Readiness says only ``ok`` or ``unavailable`` per dependency: which host failed and why goes to the server's
log, not to whoever can reach the port."""

from __future__ import annotations

import logging

from fastapi import Depends, Response, status
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from services.api.api.deps import ContextDep, metrics_auth
from services.api.api.json_body import api_router
from services.api.models import ErrorMessage, Health, Readiness

log = logging.getLogger(__name__)

router = api_router(tags=["health"])


@router.get("/healthz", operation_id="get_health", summary="Liveness")
async def healthz() -> Health:
    return Health()


@router.get(
    "/readyz",
    operation_id="get_readiness",
    summary="Readiness: Redis and the object store reachable",
    response_model=Readiness,
    responses={503: {"model": Readiness, "description": "a dependency is unreachable"}},
)
def readyz(ctx: ContextDep) -> Response:
    checks: dict[str, str] = {}
    try:
        ctx.redis.ping()
        checks["redis"] = "ok"
    except Exception:
        log.warning("readyz: Redis unreachable", exc_info=True)
        checks["redis"] = "unavailable"
    try:
        ctx.store.ping()  # one try with a short timeout: readiness is about now
        checks["store"] = "ok"
    except Exception:
        log.warning("readyz: object store unreachable", exc_info=True)
        checks["store"] = "unavailable"
    ready = all(v == "ok" for v in checks.values())
    body = Readiness(status="ready" if ready else "unavailable", checks=checks)
    return JSONResponse(
        body.model_dump(), status_code=status.HTTP_200_OK if ready else status.HTTP_503_SERVICE_UNAVAILABLE
    )


@router.get(
    "/metrics",
    operation_id="get_metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={
        200: {"content": {CONTENT_TYPE_LATEST.split(";")[0]: {"schema": {"type": "string"}}}},
        401: {"model": ErrorMessage, "description": "without the metrics token"},
        404: {"model": ErrorMessage, "description": "metrics are off (no metrics_token set)"},
    },
    dependencies=[Depends(metrics_auth)],
)
def metrics(ctx: ContextDep) -> Response:
    return Response(generate_latest(ctx.metrics.registry), media_type=CONTENT_TYPE_LATEST)
