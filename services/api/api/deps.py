"""Typed dependencies: ``Annotated[..., Depends()]`` aliases the routes declare as parameters.

They are ``async`` although none awaits anything: FastAPI runs a plain ``def`` dependency on a worker
thread, and three such hops per request cost more than the work they do."""

from __future__ import annotations

import hmac
from typing import Annotated

from dexfactory.jobs.queue import JobQueue
from dexfactory.settings import Settings
from dexfactory.storage.base import ObjectStore
from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from redis import Redis

from services.api.context import ServiceContext

bearer = HTTPBearer(auto_error=False, description="an API key; each key belongs to one tenant")


async def get_context(request: Request) -> ServiceContext:
    context: ServiceContext = request.app.state.context
    return context


ContextDep = Annotated[ServiceContext, Depends(get_context)]


async def get_settings(ctx: ContextDep) -> Settings:
    return ctx.settings


async def get_store(ctx: ContextDep) -> ObjectStore:
    return ctx.store


async def get_redis(ctx: ContextDep) -> Redis:
    return ctx.redis


async def get_queue(ctx: ContextDep) -> JobQueue:
    return ctx.queue


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[ObjectStore, Depends(get_store)]
RedisDep = Annotated[Redis, Depends(get_redis)]
QueueDep = Annotated[JobQueue, Depends(get_queue)]


async def get_tenant(
    settings: SettingsDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
) -> str:
    """The tenant owning the Bearer API key; 401 without a valid one."""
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
