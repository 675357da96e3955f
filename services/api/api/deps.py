"""Typed dependencies: ``Annotated[..., Depends()]`` aliases the routes declare as parameters.

They are ``async`` although none awaits anything: FastAPI runs a plain ``def`` dependency on a worker
thread, a hop per dependency for no work."""

from __future__ import annotations

import hmac
from typing import Annotated

from dexfactory.jobs.lifecycle import Jobs
from dexfactory.settings import Settings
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
    a valid key."""

    async def __call__(self, request: Request) -> str:  # type: ignore[override]
        credentials = await super().__call__(request)
        if credentials is None:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "missing API key: send 'Authorization: Bearer <key>'",
                headers={"WWW-Authenticate": "Bearer"},
            )
        settings: Settings = request.app.state.context.settings
        presented = credentials.credentials.encode()
        tenant = None
        for key, owner in settings.api_keys.items():  # compare every key in constant time: no timing oracle
            if hmac.compare_digest(key.encode(), presented):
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

IdempotencyKeyHeader = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=255,
        description="the same key and body return the same resource; the same key with another body is a 422",
    ),
]
