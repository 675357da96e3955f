"""Typed dependencies: ``Annotated[..., Depends()]`` aliases the routes declare as parameters.

They are ``async`` although none awaits anything: FastAPI runs a plain ``def`` dependency on a worker
thread, and three such hops per request cost more than the work they do."""

from __future__ import annotations

import hmac
from typing import Annotated

from dexfactory.settings import Settings
from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.api.context import ServiceContext

bearer = HTTPBearer(auto_error=False, description="an API key; each key belongs to one tenant")


async def get_context(request: Request) -> ServiceContext:
    context: ServiceContext = request.app.state.context
    return context


ContextDep = Annotated[ServiceContext, Depends(get_context)]


async def get_tenant(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
) -> str:
    """The tenant owning the Bearer API key; 401 without a valid one. (The settings come from the request
    rather than a dependency of their own: every request solves this one, and each level costs.)"""
    settings: Settings = request.app.state.context.settings
    if credentials is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing API key: send 'Authorization: Bearer <key>'",
            headers={"WWW-Authenticate": "Bearer"},
        )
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


TenantDep = Annotated[str, Depends(get_tenant)]
