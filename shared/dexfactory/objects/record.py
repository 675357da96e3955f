"""A library object's record: what the tenant asked for (its file, units and physical properties) and, once
imported, what the factory made of it (``ObjectResults``). Its content (file, model, pictures) lives by the
file's SHA-256 (``dexfactory.datasets.layout.object_source_key``)."""

from __future__ import annotations

import hashlib
import json
from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from dexfactory.distributions import MAX_LIBRARY_OBJECTS, MAX_SPREAD, ObjectWeight
from dexfactory.objects.collision_model import DecompositionSettings
from dexfactory.objects.object_file import Units
from dexfactory.runs import RunKind, RunTimes, ids
from dexfactory.strict_spec import StrictSpec


class ObjectProperties(StrictSpec):
    """The physical properties a tenant gives its object (density or mass, not both; neither: 650 kg/m³)."""

    units: Units = Field(Units.m, description="the unit of the file's coordinates", strict=False)
    density_kg_m3: float | None = Field(None, gt=10.0, le=25_000.0, description="kg/m³; or give mass_kg")
    mass_kg: float | None = Field(None, gt=0.001, le=20.0, description="kg; sets the density from the volume")
    friction: float = Field(1.0, gt=0.05, le=3.0, description="sliding friction against the hand")
    rgba: tuple[float, float, float, float] | None = Field(
        None, description="colour, each 0–1; none: the file's own colours, or the factory's default", strict=False
    )

    @model_validator(mode="after")
    def _one_of_density_and_mass(self) -> ObjectProperties:
        if self.density_kg_m3 is not None and self.mass_kg is not None:
            raise ValueError("give density_kg_m3 or mass_kg, not both (the mass sets the density from the volume)")
        if self.rgba is not None and not all(0.0 <= c <= 1.0 for c in self.rgba):
            raise ValueError(f"rgba values must each be within 0–1, got {list(self.rgba)}")
        return self

    def model_id(self, settings: DecompositionSettings) -> str:
        """What the object's model depends on besides its file: 16 hex of a hash of these and ``settings``."""
        blob = json.dumps([self.model_dump(mode="json"), settings.to_dict()], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


class ObjectSource(StrictSpec):
    """``POST /objects/import``: a file in a store, and what ``POST /objects``'s form says of it."""

    source: str = Field(
        pattern=r"^(s3://|local:).+", max_length=1024,
        description="s3://bucket/…/mug.stl (read with the server's credentials) or local:<path> under its import root",
    )  # fmt: skip
    name: str | None = Field(None, max_length=120, description="a label; default: the file's name")
    properties: ObjectProperties = ObjectProperties()


class CollisionSummary(BaseModel):
    parts: int
    hull_vertices: int
    input_faces: int = Field(description="faces of the mesh decomposed (after decimation)")
    seconds: float
    settings: dict[str, float | int]


class FittedSuperquadric(BaseModel):
    shape: dict[str, float] = Field(description="a1, a2, a3 (m), eps1, eps2")
    centre_m: list[float]
    rotation: list[list[float]] = Field(description="3×3, columns the superquadric's axes in the object frame")
    rms_error_m: float = Field(description="RMS distance of the object's surface to the fitted one")
    points: int


class ObjectResults(BaseModel):
    """What the import made: measured sizes, mass, repairs, the collision model and the fitted superquadric."""

    extents_m: list[float]
    volume_m3: float
    mass_kg: float
    density_kg_m3: float
    watertight: bool = Field(description="whether the file's mesh was closed as uploaded (a cloud: false)")
    repairs: list[str] = Field(description="what the import changed to make it a closed solid")
    collision: CollisionSummary | None = Field(description="the convex parts (none: a cloud's superquadric)")
    superquadric: FittedSuperquadric
    rest_poses: int = Field(description="stable poses lying objects are drawn from")
    import_s: float


class ObjectView(RunTimes):
    """A library object as its tenant sees it."""

    model_config = ConfigDict(extra="forbid")

    object_id: str
    name: str
    filename: str
    format: str
    kind: Literal["mesh", "point_cloud"]
    content_sha256: str
    size_bytes: int
    properties: ObjectProperties
    created_at: datetime
    results: ObjectResults | None = None


class ObjectRecord(ObjectView):
    """The stored record: the view, its owner and where its content is."""

    tenant: str
    model_id: str = Field(description="what its model depends on besides the file (ObjectProperties.model_id)")
    source_key: str
    model_key: str
    pictures_key: str


OBJECTS = RunKind(
    prefix=ids.OBJECT, folder="objects", file="object.json", record=ObjectRecord, id_field="object_id", noun="object"
)
OBJECT_ID = OBJECTS.id_pattern


class DistributionFitRequest(StrictSpec):
    """``POST /objects/fit-distribution``: the objects p(φ) is fitted to, and how far it spreads around them."""

    objects: list[ObjectWeight] = Field(min_length=1, max_length=MAX_LIBRARY_OBJECTS)
    axis_spread: float = Field(0.1, ge=0.0, le=MAX_SPREAD, description="relative σ of each semi-axis")
    eps_spread: float = Field(0.1, ge=0.0, le=MAX_SPREAD, description="σ of each exponent")


class FittedObject(BaseModel):
    object_id: str
    name: str
    superquadric: FittedSuperquadric
