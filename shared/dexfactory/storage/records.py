"""Typed records in an object store: a pydantic model per JSON object, read and updated whole."""

from __future__ import annotations

import re
from datetime import UTC, datetime
from typing import Any, TypeVar

from pydantic import BaseModel

from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

M = TypeVar("M", bound=BaseModel)

#: Ids that can name a record in the store: one key segment (no '/', not '.' or '..').
_RECORD_ID = re.compile(r"^(?!\.{1,2}$)[A-Za-z0-9_.\-]{1,128}$")


def is_record_id(value: str) -> bool:
    """Whether ``value`` can be a record's id (a user's id that cannot is simply not found)."""
    return bool(_RECORD_ID.match(value))


def read_record(store: ObjectStore, key: str, model: type[M]) -> M | None:
    """The record at ``key``, or None when there is none."""
    try:
        return model.model_validate(store.get_json(key))
    except ObjectNotFoundError:
        return None


def update_record(
    store: ObjectStore, key: str, model: type[M], fields: dict[str, Any], *, new: dict[str, Any] | None = None
) -> M:
    """Read-modify-write: ``fields`` over the stored record (or over ``new`` when there is none and it is
    given), stamped ``updated_at``, so fields another writer owns (the API's ``tenant``) survive."""
    try:
        current: dict[str, Any] = store.get_json(key)
    except ObjectNotFoundError:
        if new is None:
            raise
        current = new
    record = model.model_validate({**current, **fields, "updated_at": datetime.now(UTC)})
    store.put_json(key, record.model_dump(mode="json"))
    return record
