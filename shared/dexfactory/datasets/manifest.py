"""A dataset's manifest (``manifest.json``, written last by finalize): its presence means the dataset exists."""

from __future__ import annotations

from typing import Any

from dexfactory.datasets import layout
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore


def load_manifest(store: ObjectStore, dataset_id: str) -> dict[str, Any] | None:
    try:
        manifest: dict[str, Any] = store.get_json(layout.dataset_prefix(dataset_id) + layout.MANIFEST_PATH)
        return manifest
    except ObjectNotFoundError:
        return None
