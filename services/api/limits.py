"""What one request may send, and what a 405 says: the body-size limit (413) and the ``Allow`` header.

``BodyLimitMiddleware`` answers 413 before the app sees a body larger than ``max_body_bytes``: at once when
``Content-Length`` says so, else once the bytes streamed in (chunked, or a lying length) pass the limit. The
body is read into memory first (it is at most the limit), then handed to the app as one message.

``allowed_methods`` is what a 405's ``Allow`` lists: every method of the path the request's URL names, the
most specific one when several match (``/datasets/import`` before ``/datasets/{dataset_id}``), where
Starlette's router names only the methods of the first route it tried.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping

from starlette.types import ASGIApp, Message, Receive, Scope, Send


class BodyLimitMiddleware:
    """:param path_limits: a larger limit for the bodies sent to these exact paths (uploads)."""

    def __init__(self, app: ASGIApp, max_body_bytes: int, path_limits: Mapping[str, int] | None = None) -> None:
        self.app, self.max_body_bytes, self.path_limits = app, max_body_bytes, dict(path_limits or {})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.path_limits.get(scope["path"], self.max_body_bytes)
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await self._too_large(send, limit)
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > limit:
                await self._too_large(send, limit)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # after the body: the client's disconnect, when it comes

        await self.app(scope, replay, send)

    async def _too_large(self, send: Send, limit: int) -> None:
        setting = "max_body_bytes" if limit == self.max_body_bytes else "max_object_bytes"
        detail = f"the request body is larger than this server's limit of {limit} bytes ({setting})"
        payload = json.dumps({"detail": detail}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode()),
                   (b"connection", b"close")]  # fmt: skip
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": payload})


def _pattern(template: str) -> str:
    return re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template))  # re.escape writes { as \{


HTTP_METHODS = frozenset({"GET", "PUT", "POST", "DELETE", "OPTIONS", "HEAD", "PATCH", "TRACE"})


def allowed_methods(paths: Mapping[str, Mapping[str, object]], path: str) -> list[str] | None:
    """The methods the API's OpenAPI ``paths`` document for ``path``: of the most specific template that
    matches it (fewest parameters). None: no documented path matches (a route outside the document)."""
    matching = [template for template in paths if re.fullmatch(_pattern(template), path)]
    if not matching:
        return None
    best = min(matching, key=lambda template: (template.count("{"), -len(template)))
    return sorted(method.upper() for method in paths[best] if method.upper() in HTTP_METHODS)
