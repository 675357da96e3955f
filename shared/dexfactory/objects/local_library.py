"""Library objects without the services: mesh or point cloud files imported straight into a local store, for
the local commands (``dexfactory train-residual --objects``). The same content keys as the services' import,
and ids made from the file's SHA-256, so the same file is the same object wherever it is imported."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

from dexfactory.datasets import layout
from dexfactory.distributions import Distribution, LibraryObjectRef, LibraryObjects
from dexfactory.objects.collision_model import DecompositionSettings
from dexfactory.objects.object_file import Units, read_object_file
from dexfactory.objects.object_model import build_object_model
from dexfactory.objects.record import ObjectProperties
from dexfactory.storage.base import ObjectStore


def local_object_id(content_sha256: str) -> str:
    """An object id (``obj-…``, the run id format) made from a file's SHA-256."""
    return f"obj-{content_sha256[:12]}-{content_sha256[12:20]}"


def add_local_objects(
    store: ObjectStore,
    paths: Sequence[Path],
    *,
    units: Units = Units.m,
    scale: Distribution | None = None,
    pose: str = "rest",
) -> LibraryObjects:
    """Import each file's model into ``store`` (skipped where it is already there) and answer the
    ``object_distribution`` that draws them with equal weights."""
    properties = ObjectProperties(units=units)
    model_id = properties.model_id(DecompositionSettings())
    refs = []
    for path in paths:
        data = Path(path).read_bytes()
        sha = hashlib.sha256(data).hexdigest()
        key = layout.object_model_key(sha, model_id)
        if not store.exists(key):
            source = read_object_file(data, Path(path).name, units)
            built = build_object_model(source, Path(path).stem)
            store.put_bytes(key, built.model.to_npz())
        refs.append(LibraryObjectRef(id=local_object_id(sha), content_sha256=sha, model_id=model_id))
    fields: dict[str, object] = {"kind": "library", "objects": refs, "pose": pose}
    if scale is not None:
        fields["scale"] = scale
    return LibraryObjects.model_validate(fields)
