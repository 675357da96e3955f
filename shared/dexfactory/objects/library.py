"""Library objects in a run: a spec's references resolved to their content when the run is made (so deleting
an object's record later does not matter), their models read from the store by that content, and the objects
a run grasps drawn from its p(φ), superquadrics or library objects alike."""

from __future__ import annotations

import numpy as np
from pydantic import ValidationError

from dexfactory.datasets import layout
from dexfactory.distributions import AnyObjectDistribution, LibraryObjectRef, LibraryObjects
from dexfactory.geometry.mesh_object import GraspedObject, MeshObject
from dexfactory.lru import LRUCache
from dexfactory.objects.object_model import ObjectModel, mesh_object
from dexfactory.objects.record import OBJECTS
from dexfactory.runs import RunStatus
from dexfactory.storage.base import ObjectStore


class ObjectRefError(ValueError):
    """A spec names an object the tenant cannot use; ``index`` is its place in the spec's list."""

    def __init__(self, index: int, object_id: str, message: str) -> None:
        super().__init__(message)
        self.index, self.object_id = index, object_id


def resolve_ref(store: ObjectStore, tenant: str, ref: LibraryObjectRef, index: int = 0) -> LibraryObjectRef:
    """``ref`` resolved to its content (file and model); ``ObjectRefError`` for an object that is not the
    tenant's (another tenant's reads as one that does not exist) or not imported."""
    try:
        record = OBJECTS.read(store, ref.id)
    except ValidationError:
        record = None
    if record is None or record.tenant != tenant:
        raise ObjectRefError(index, ref.id, f"no object {ref.id!r}; give the id of one of yours (GET /objects)")
    if record.status != RunStatus.succeeded:
        message = f"object {ref.id!r} is {record.status}: only an imported one can be grasped"
        raise ObjectRefError(index, ref.id, message)
    return ref.model_copy(update={"content_sha256": record.content_sha256, "model_id": record.model_id})


def resolve_objects(store: ObjectStore, tenant: str, library: LibraryObjects) -> LibraryObjects:
    """``library`` with each object resolved to its content (``resolve_ref``)."""
    refs = [resolve_ref(store, tenant, ref, i) for i, ref in enumerate(library.objects)]
    return library.model_copy(update={"objects": refs})


class ObjectLibrary:
    """Models by (content SHA-256, model id), and the scaled objects made of them, least recently used
    evicted."""

    def __init__(self, store: ObjectStore | None, capacity: int = 256) -> None:
        self.store = store
        self._models = LRUCache[tuple[str, str], ObjectModel](capacity)
        self._objects = LRUCache[tuple[str, str, float, bool], MeshObject](capacity)

    def model(self, ref: LibraryObjectRef) -> ObjectModel:
        if ref.content_sha256 is None or ref.model_id is None:
            raise ValueError(f"object {ref.id!r} was not resolved to its content (the job's record is older?)")
        key = (ref.content_sha256, ref.model_id)
        model = self._models.get(key)
        if model is None:
            if self.store is None:
                raise LookupError(f"object {ref.id!r} was not loaded (a library without a store)")
            data = self.store.get_bytes(layout.object_model_key(*key))
            model = self._models.put(key, ObjectModel.from_npz(data))
        return model

    def preloaded(self, library: LibraryObjects) -> ObjectLibrary:
        """A library holding every model ``library`` names, and no store: what can be pickled into the
        processes of a vectorised environment."""
        loaded = ObjectLibrary(None, capacity=max(len(library.objects), 1))
        for ref in library.objects:
            model = self.model(ref)
            assert ref.content_sha256 is not None and ref.model_id is not None
            loaded._models.put((ref.content_sha256, ref.model_id), model)
        return loaded

    def grasped(self, ref: LibraryObjectRef, scale: float, *, standing: bool) -> MeshObject:
        assert ref.content_sha256 is not None and ref.model_id is not None
        key = (ref.content_sha256, ref.model_id, scale, standing)
        found = self._objects.get(key)
        if found is not None:
            return found
        made = mesh_object(
            self.model(ref), object_id=ref.id, content_sha256=ref.content_sha256, model_id=ref.model_id,
            scale=scale, standing=standing,
        )  # fmt: skip
        return self._objects.put(key, made)


def draw_objects(
    dist: AnyObjectDistribution, rng: np.random.Generator, n: int, library: ObjectLibrary | None
) -> list[GraspedObject]:
    """``n`` objects from p(φ): superquadrics, or library objects at drawn scales (``library`` finds them)."""
    if not isinstance(dist, LibraryObjects):
        return list(dist.sample(rng, n))
    if library is None:
        raise ValueError("drawing library objects needs the object library (its store)")
    standing = dist.pose == "standing"
    return [library.grasped(ref, scale, standing=standing) for ref, scale in dist.sample(rng, n)]
