"""A 422 for what only the server can check (a limit, a record that must exist), shaped like pydantic's own
errors, so it reads as any other invalid value does (``services.api.main`` renders it)."""

from __future__ import annotations

from fastapi.exceptions import RequestValidationError


def rejected(loc: tuple[str | int, ...], messages: str | list[str], value: object) -> RequestValidationError:
    """One error per message, each naming ``loc`` (``("body", "datasets", 0, "id")``) and the value sent."""
    texts = [messages] if isinstance(messages, str) else messages
    return RequestValidationError([{"loc": loc, "msg": m, "type": "value_error", "input": value} for m in texts])
