"""Request bodies read as JSON Schema reads numbers: ``100.0`` is an integer.

The specs are strict (a string is not a number), and pydantic's strict ``int`` refuses every float. The
published schema's ``integer`` does not — a number with no fraction is one — and clients send them: a
browser's JavaScript, YAML writers, a fuzzer. So the body's integral floats are parsed as ints, which a
strict ``float`` field takes as well; nothing else changes.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.routing import APIRoute


def _number(text: str) -> int | float:
    value = float(text)
    return int(value) if value.is_integer() else value


def loads(body: bytes) -> Any:
    """``json.loads`` with integral floats (``3.0``, ``1e3``) as ints."""
    return json.loads(body, parse_float=_number)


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
