"""The collision model of a library object: convex parts from CoACD (Wei et al. 2022), as MuJoCo collides
convex geometry only. A convex mesh is its own single part. A large mesh is decimated before decomposing
(CoACD's cost grows with the faces; a collision model needs few)."""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass

import numpy as np
import trimesh

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DecompositionSettings:
    """:param concavity: CoACD's threshold, the largest concavity a part may keep (relative to the object's
        size; lower: more, tighter parts).
    :param max_parts: most convex parts.
    :param max_hull_vertices: most vertices of each part's hull.
    :param max_input_faces: meshes with more faces are decimated to this many first.
    :param seed: CoACD's random seed (a fixed seed gives the same parts)."""

    concavity: float = 0.05
    max_parts: int = 16
    max_hull_vertices: int = 64
    max_input_faces: int = 4000
    seed: int = 0

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


@dataclass(frozen=True)
class CollisionModel:
    """:param parts: convex hulls, in the mesh's frame (metres).
    :param input_faces: faces of the mesh that was decomposed (after any decimation).
    :param seconds: how long the decomposition took."""

    parts: tuple[trimesh.Trimesh, ...]
    settings: DecompositionSettings
    input_faces: int
    seconds: float

    @property
    def hull_vertices(self) -> int:
        return int(sum(len(part.vertices) for part in self.parts))

    def summary(self) -> dict[str, object]:
        return {
            "parts": len(self.parts),
            "hull_vertices": self.hull_vertices,
            "input_faces": self.input_faces,
            "seconds": round(self.seconds, 3),
            "settings": self.settings.to_dict(),
        }


def decompose(mesh: trimesh.Trimesh, settings: DecompositionSettings | None = None) -> CollisionModel:
    """Convex parts covering the closed ``mesh``."""
    settings = settings or DecompositionSettings()
    started = time.perf_counter()
    if mesh.is_convex:
        hull = _bounded_hull(np.asarray(mesh.vertices), settings.max_hull_vertices)
        return CollisionModel((hull,), settings, len(mesh.faces), time.perf_counter() - started)
    source = mesh
    if len(mesh.faces) > settings.max_input_faces:
        source = mesh.simplify_quadric_decimation(face_count=settings.max_input_faces)
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(source.vertices), np.asarray(source.faces)),
        threshold=settings.concavity,
        max_convex_hull=settings.max_parts,
        max_ch_vertex=settings.max_hull_vertices,
        seed=settings.seed,
    )
    hulls = tuple(_bounded_hull(np.asarray(v), settings.max_hull_vertices) for v, _ in parts)
    return CollisionModel(hulls, settings, len(source.faces), time.perf_counter() - started)


def _bounded_hull(vertices: np.ndarray, max_vertices: int) -> trimesh.Trimesh:
    """The convex hull of ``vertices`` with at most ``max_vertices`` vertices (the farthest-spread subset)."""
    hull: trimesh.Trimesh = trimesh.convex.convex_hull(vertices)
    if len(hull.vertices) <= max_vertices:
        return hull
    points = np.asarray(hull.vertices)
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(axis=0), axis=1)))]
    distance = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < max_vertices:
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[-1]], axis=1))
    bounded: trimesh.Trimesh = trimesh.convex.convex_hull(points[chosen])
    return bounded
