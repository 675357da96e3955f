"""Request bodies read as JSON Schema reads numbers: ``100.0`` is an integer (``dexfactory.schema_numbers``,
the rule the CLI applies to spec files too).
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Any

from dexfactory.schema_numbers import loads
from fastapi import APIRouter, Request, Response
from fastapi.routing import APIRoute


class SchemaNumbersRequest(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            self._json = loads(await self.body())
        return self._json


class SchemaNumbersRoute(APIRoute):
    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route_handler(request: Request) -> Response:
            return await handler(SchemaNumbersRequest(request.scope, request.receive))

        return route_handler


def api_router(**kwargs: Any) -> APIRouter:
    """An ``APIRouter`` whose routes read bodies this way (every router of the API is one)."""
    return APIRouter(route_class=SchemaNumbersRoute, **kwargs)
