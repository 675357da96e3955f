"""Importing a library object: its file (already in the store, checked by the API) becomes its simulation
model and pictures, and its record says what was made, or why it could not be.

Deterministic for a file and its properties: the model lives under the hash of both
(``ObjectProperties.model_id``), so a retried import writes the same content again.
"""

from __future__ import annotations

import logging
import time
from datetime import UTC, datetime

from dexfactory.objects.object_file import ObjectFileError, read_object_file
from dexfactory.objects.object_model import BuiltObject, build_object_model
from dexfactory.objects.pictures import object_panels, png_bytes
from dexfactory.objects.record import (
    OBJECTS,
    CollisionSummary,
    FittedSuperquadric,
    ObjectRecord,
    ObjectResults,
)
from dexfactory.runs import ENDED, RunStatus
from dexfactory.storage.base import ObjectStore

log = logging.getLogger(__name__)


def import_object(store: ObjectStore, object_id: str) -> ObjectRecord:
    """Build object ``object_id``'s model and pictures and end its record ``succeeded`` with the results, or
    ``failed`` with what was wrong with the file. An object already ended is left as it is."""
    record = OBJECTS.read(store, object_id)
    if record is None:
        raise LookupError(f"no object {object_id!r}")
    if record.status in ENDED:
        return record
    started = time.perf_counter()
    OBJECTS.update(store, object_id, status=RunStatus.running, started_at=_now())
    try:
        source = read_object_file(store.get_bytes(record.source_key), record.filename, record.properties.units)
        p = record.properties
        built = build_object_model(
            source, record.name, density_kg_m3=p.density_kg_m3, mass_kg=p.mass_kg, friction=p.friction
        )
    except ObjectFileError as error:
        log.info("object %s: refused: %s", object_id, error)
        return OBJECTS.update(store, object_id, status=RunStatus.failed, finished_at=_now(), error=str(error))
    store.put_bytes(record.model_key, built.model.to_npz())
    rgba = record.properties.rgba or source.colour_rgba
    store.put_bytes(record.pictures_key, png_bytes(object_panels(built.model, rgba)), "image/png")
    results = _results(built, import_s=round(time.perf_counter() - started, 3))
    return OBJECTS.update(store, object_id, status=RunStatus.succeeded, finished_at=_now(), results=results)


def _results(built: BuiltObject, *, import_s: float) -> ObjectResults:
    """A cloud has no surface of its own to be closed: not watertight."""
    model = built.model
    fit = model.fit.to_dict()
    return ObjectResults(
        extents_m=[round(float(e), 6) for e in model.mesh.extents],
        volume_m3=model.volume_m3,
        mass_kg=model.mass_kg,
        density_kg_m3=model.mass_kg / model.volume_m3,
        watertight=built.repair.watertight_before if built.repair is not None else False,
        repairs=list(built.repair.actions) if built.repair is not None else [],
        collision=CollisionSummary.model_validate(built.collision.summary()) if built.collision else None,
        superquadric=FittedSuperquadric.model_validate(fit),
        rest_poses=len(model.rest_poses),
        import_s=import_s,
    )


def _now() -> datetime:
    return datetime.now(UTC)
