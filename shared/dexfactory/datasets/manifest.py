"""A dataset's manifest (``manifest.json``, written last by finalize): its presence means the dataset exists."""

from __future__ import annotations

from typing import Any

from dexfactory.datasets import layout
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore


def manifest_files(manifest: Any) -> dict[str, dict[str, Any]] | None:
    """A parsed manifest's ``files`` (key → ``{"sha256": ..., "size": ...}``), None when it is not shaped as
    one: an object whose ``files`` give a SHA-256 string per file (ours, or another tool's)."""
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict) or not all(
        isinstance(meta, dict) and isinstance(meta.get("sha256"), str) for meta in files.values()
    ):
        return None
    return files


def load_manifest(store: ObjectStore, dataset_id: str) -> dict[str, Any] | None:
    try:
        manifest: dict[str, Any] = store.get_json(layout.dataset_prefix(dataset_id) + layout.MANIFEST_PATH)
        return manifest
    except ObjectNotFoundError:
        return None


def write_dataset_marker(store: ObjectStore, tenant: str, dataset_id: str, manifest: dict[str, Any]) -> None:
    """The tenant's index entry for a dataset (from its manifest): what GET /datasets lists without reading
    manifests."""
    store.put_json(
        layout.tenant_marker_key(tenant, "datasets", dataset_id),
        {
            "dataset_id": dataset_id,
            "episodes": manifest["info"]["total_episodes"],
            "frames": manifest["info"]["total_frames"],
            "yield": manifest["yield"],
            "jobs": [j["job_id"] for j in manifest["jobs"]],
            "created_at": manifest["created_at"],
            "updated_at": manifest["updated_at"],
        },
    )
