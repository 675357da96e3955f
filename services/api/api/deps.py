"""Typed dependencies: ``Annotated[..., Depends()]`` aliases the routes declare as parameters.

They are ``async`` although none awaits anything: FastAPI runs a plain ``def`` dependency on a worker
thread, a hop per dependency for no work."""

from __future__ import annotations

import hashlib
import hmac
from typing import Annotated

from dexfactory.jobs.lifecycle import Jobs
from fastapi import Depends, Header, HTTPException, Request, status
from fastapi.security import HTTPBearer

from services.api.context import ServiceContext


async def get_context(request: Request) -> ServiceContext:
    context: ServiceContext = request.app.state.context
    return context


ContextDep = Annotated[ServiceContext, Depends(get_context)]


async def get_jobs(request: Request) -> Jobs:
    context: ServiceContext = request.app.state.context
    return context.jobs


JobsDep = Annotated[Jobs, Depends(get_jobs)]


class ApiKeyAuth(HTTPBearer):
    """Bearer API keys, each belonging to one tenant. As a dependency it is the caller's tenant; 401 without
    a valid key. The settings keep only the keys' SHA-256s: the presented key's digest is compared with every
    one of them, each in constant time (no early exit, so the timing says nothing of which key or how much of
    one matched)."""

    async def __call__(self, request: Request) -> str:  # type: ignore[override]
        credentials = await super().__call__(request)
        if credentials is None:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "missing API key: send 'Authorization: Bearer <key>'",
                headers={"WWW-Authenticate": "Bearer"},
            )
        context: ServiceContext = request.app.state.context
        presented = hashlib.sha256(credentials.credentials.encode()).digest()
        tenant = None
        for digest, owner in context.api_key_digests:
            if hmac.compare_digest(digest, presented):
                tenant = owner
        if tenant is None:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "invalid API key",
                headers={"WWW-Authenticate": 'Bearer error="invalid_token"'},
            )
        return tenant


api_key_auth = ApiKeyAuth(
    auto_error=False, scheme_name="HTTPBearer", description="an API key; each key belongs to one tenant"
)


TenantDep = Annotated[str, Depends(api_key_auth)]


async def metrics_auth(request: Request) -> None:
    """``GET /metrics``: 404 while no ``metrics_token`` is set (off), else 401 without that Bearer token. A
    separate token: a tenant's API key does not read the factory's metrics."""
    token = request.app.state.context.settings.metrics_token
    if token is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "metrics are off on this server (set DEXFACTORY_METRICS_TOKEN)")
    scheme, _, presented = request.headers.get("Authorization", "").partition(" ")
    expected = hashlib.sha256(token.get_secret_value().encode()).digest()
    if scheme.lower() != "bearer" or not hmac.compare_digest(hashlib.sha256(presented.encode()).digest(), expected):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "missing or wrong metrics token", headers={"WWW-Authenticate": "Bearer"}
        )


IdempotencyKeyHeader = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=255,
        description="the same key and body return the same resource; the same key with another body is a 422",
    ),
]
