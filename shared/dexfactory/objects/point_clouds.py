"""Point clouds made from a mesh: its whole surface, or what one camera sees of it (with sensor noise)."""

from __future__ import annotations

import numpy as np
import trimesh
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def surface_cloud(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """``n`` points drawn uniformly by area over the surface, and their outward normals."""
    points, faces = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
    return np.asarray(points, dtype=np.float64), np.asarray(mesh.face_normals[faces], dtype=np.float64)


def view_cloud(
    mesh: trimesh.Trimesh,
    camera_m: FloatArray,
    n: int,
    rng: np.random.Generator,
    *,
    noise_m: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """The part of ``n`` surface samples that a camera at ``camera_m`` sees (first hit along its ray), with
    Gaussian depth noise of ``noise_m`` along each ray, and their normals."""
    points, normals = surface_cloud(mesh, n, rng)
    camera = np.asarray(camera_m, dtype=np.float64)
    facing = np.einsum("ij,ij->i", normals, camera - points) > 0
    points, normals = points[facing], normals[facing]
    rays = points - camera
    distance = np.linalg.norm(rays, axis=1)
    directions = rays / distance[:, None]
    hits, ray_index, _ = mesh.ray.intersects_location(
        np.repeat(camera[None, :], len(points), axis=0), directions, multiple_hits=False
    )
    first = np.full(len(points), np.inf)
    first[ray_index] = np.linalg.norm(hits - camera, axis=1)
    visible = distance <= first + 1e-6
    points, directions, normals = points[visible], directions[visible], normals[visible]
    if noise_m > 0:
        points = points + directions * rng.normal(0.0, noise_m, len(points))[:, None]
    return points, normals
