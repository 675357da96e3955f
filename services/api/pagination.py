"""Cursor pages over a tenant's marker objects (``tenants/<tenant>/<kind>/<id>``), newest first.

Ids sort by creation time (jobs, policies) or by name (datasets); the cursor is the last id of the previous
page, so pages stay stable while new resources arrive at the front.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from dexfactory.datasets import layout
from dexfactory.storage.base import ObjectStore

T = TypeVar("T")


def page(
    store: ObjectStore,
    tenant: str,
    kind: str,
    *,
    limit: int,
    cursor: str | None,
    load: Callable[[str], T | None],
    newest_first: bool = True,
) -> tuple[list[T], str | None]:
    """Up to ``limit`` items after ``cursor``; ``load`` returns None to skip an id (filtered out or gone).
    Returns the items and the next cursor (None on the last page)."""
    prefix = layout.tenant_prefix(tenant, kind)
    ids = sorted((k.removeprefix(prefix) for k in store.list(prefix)), reverse=newest_first)
    if cursor is not None:
        ids = [i for i in ids if (i < cursor if newest_first else i > cursor)]
    items: list[T] = []
    last: str | None = None
    for resource_id in ids:
        if len(items) == limit:
            return items, last
        item = load(resource_id)
        if item is not None:
            items.append(item)
            last = resource_id
    return items, None
