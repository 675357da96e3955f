"""A grasped object given by meshes (a library object), as the simulator takes it beside a superquadric.

It offers what the scene, the planner and the residual policy read of a ``ShapeParams``: the mesh it renders
and plans from, a ray to its surface, its superquadric φ (the fitted one: the residual's shape input) and a
record of what it is. Unlike a superquadric it collides through its convex ``parts`` and has its own mass
properties (at the scene's reference density) and rest poses.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from dexfactory.geometry.superquadric import ShapeParams

FloatArray = NDArray[np.float64]

#: A rest pose that tilts the file's vertical axis more than this from the vertical (degrees) lies it down.
LYING_TILT_DEG = 30.0


@dataclass(frozen=True, eq=False)
class MeshObject:
    """:param object_id: the library object's id; ``content_sha256`` its file's; ``model_id`` its model's.
    :param scale: the factor its meshes were scaled by (1: as uploaded).
    :param mesh: the closed surface (object frame: origin at the centre of mass, metres).
    :param parts: convex collision parts, same frame.
    :param superquadric: the superquadric fitted to it (scaled), what a residual policy reads as φ.
    :param rest_poses: rotations (N, 3, 3) it rests in, most probable first.
    :param standing: whether it starts as the file stands it (else in its most stable lying rest pose).
    :param density_kg_m3: its own density, kg/m³ (None: a run draws one, as for superquadrics).
    :param friction: its own sliding friction against the hand."""

    object_id: str
    content_sha256: str
    model_id: str
    scale: float
    mesh: trimesh.Trimesh
    parts: tuple[trimesh.Trimesh, ...]
    superquadric: ShapeParams
    rest_poses: FloatArray
    standing: bool = False
    density_kg_m3: float | None = None
    friction: float = 1.0

    @property
    def key(self) -> tuple[str, str, float, bool]:
        return (self.content_sha256, self.model_id, self.scale, self.standing)

    def __hash__(self) -> int:
        return hash(self.key)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, MeshObject) and self.key == other.key

    # What the residual policy and the episode records read of a superquadric.
    @property
    def a1(self) -> float:
        return self.superquadric.a1

    @property
    def a2(self) -> float:
        return self.superquadric.a2

    @property
    def a3(self) -> float:
        return self.superquadric.a3

    @property
    def eps1(self) -> float:
        return self.superquadric.eps1

    @property
    def eps2(self) -> float:
        return self.superquadric.eps2

    def to_dict(self) -> dict[str, Any]:
        return {**self.superquadric.to_dict(), "object_id": self.object_id, "content_sha256": self.content_sha256,
                "scale": self.scale}  # fmt: skip

    def short_label(self) -> str:
        return f"{self.object_id} ×{self.scale:.2f}"

    @cached_property
    def lying_rotation(self) -> FloatArray:
        """Its most probable rest pose that lies it down (identity when it rests only upright)."""
        for R in self.rest_poses:
            if np.degrees(np.arccos(np.clip(abs(R[2, 2]), 0.0, 1.0))) > LYING_TILT_DEG:  # upside down stands
                return np.asarray(R, dtype=np.float64)
        return np.eye(3)

    def ray_surface(self, origin: FloatArray, direction: FloatArray, max_range_m: float = 1.0) -> FloatArray:
        """First surface point along origin + t·direction (object frame, metres); ValueError on a miss."""
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        hits, _, _ = self.mesh.ray.intersects_location([np.asarray(origin, float)], [d], multiple_hits=True)
        if len(hits) == 0:
            raise ValueError("ray does not meet the object")
        distance = (hits - origin) @ d
        ahead = distance[(distance >= 0) & (distance <= max_range_m)]
        if ahead.size == 0:
            raise ValueError("ray does not meet the object within range")
        result: FloatArray = np.asarray(origin, float) + float(ahead.min()) * d
        return result


#: Whatever the simulator grasps: a superquadric or a mesh object.
GraspedObject = ShapeParams | MeshObject
