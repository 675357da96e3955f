"""Realistic household shapes made in code, for tests and benchmarks: nothing is downloaded.

Each is a watertight triangle mesh in metres, z up, resting on z = 0, built from trimesh primitives, surfaces
of revolution and manifold3d booleans. Their sizes are those of the real things the hand picks up.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _revolve(profile_m: list[tuple[float, float]], sections: int = 48) -> trimesh.Trimesh:
    """A solid of revolution about z from a (radius, height) profile that starts and ends on the axis."""
    mesh: trimesh.Trimesh = trimesh.creation.revolve(np.asarray(profile_m, dtype=np.float64), sections=sections)
    mesh.fix_normals()
    return mesh


def _about_x(angle_rad: float) -> FloatArray:
    """A 4×4 rotation about x."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0, 0.0], [0.0, c, -s, 0.0], [0.0, s, c, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _cylinder(radius_m: float, height_m: float, z0_m: float = 0.0, sections: int = 48) -> trimesh.Trimesh:
    mesh: trimesh.Trimesh = trimesh.creation.cylinder(radius=radius_m, height=height_m, sections=sections)
    mesh.apply_translation([0.0, 0.0, z0_m + height_m / 2.0])
    return mesh


def mug() -> trimesh.Trimesh:
    """A mug: 8 cm across, 9.5 cm tall, 4 mm walls, a ring handle."""
    body = _cylinder(0.04, 0.095).difference(_cylinder(0.036, 0.095, z0_m=0.006))
    handle = trimesh.creation.torus(major_radius=0.026, minor_radius=0.006, major_sections=32, minor_sections=12)
    handle.apply_transform(_about_x(np.pi / 2))
    handle.apply_translation([0.052, 0.0, 0.05])
    handle = handle.difference(_cylinder(0.039, 0.095))
    result: trimesh.Trimesh = body.union(handle)
    return result


def bowl() -> trimesh.Trimesh:
    """A bowl: 15 cm across, 6 cm deep, on a foot ring."""
    outer = [(0.0, 0.0), (0.035, 0.0), (0.035, 0.006), (0.06, 0.025), (0.075, 0.06), (0.0, 0.06)]
    inner = [(0.0, 0.01), (0.045, 0.018), (0.069, 0.06), (0.0, 0.07)]
    result: trimesh.Trimesh = _revolve(outer).difference(_revolve(inner))
    return result


def bottle() -> trimesh.Trimesh:
    """A bottle: 7 cm across, 21 cm tall, a shoulder and a neck (solid: its cap is on)."""
    profile = [
        (0.0, 0.0), (0.033, 0.0), (0.035, 0.004), (0.035, 0.13), (0.028, 0.155),
        (0.015, 0.175), (0.014, 0.21), (0.0, 0.21),
    ]  # fmt: skip
    return _revolve(profile)


def can() -> trimesh.Trimesh:
    """A drinks can: 6.6 cm across, 12 cm tall, with its rims."""
    profile = [(0.0, 0.0), (0.026, 0.0), (0.033, 0.01), (0.033, 0.108), (0.027, 0.118), (0.027, 0.12), (0.0, 0.12)]
    return _revolve(profile)


def box_with_hole() -> trimesh.Trimesh:
    """A block 10 × 6 × 5 cm with a 3 cm hole through it."""
    block = trimesh.creation.box(extents=[0.10, 0.06, 0.05])
    block.apply_translation([0.0, 0.0, 0.025])
    hole = trimesh.creation.cylinder(radius=0.015, height=0.08, sections=32)
    hole.apply_transform(_about_x(np.pi / 2))
    hole.apply_translation([0.0, 0.0, 0.025])
    result: trimesh.Trimesh = block.difference(hole)
    return result


def banana(rings: int = 40, sides: int = 20) -> trimesh.Trimesh:
    """A banana: a tube along a 100° arc of radius 10 cm, 3.6 cm thick in the middle, tapered, capped."""
    angles = np.linspace(-np.radians(50.0), np.radians(50.0), rings)
    t = np.linspace(0.0, 1.0, rings)
    radius = 0.006 + 0.012 * np.sin(np.pi * t) ** 0.6
    centres = np.stack([0.10 * np.sin(angles), np.zeros(rings), 0.10 * (1.0 - np.cos(angles))], axis=1)
    tangents = np.stack([np.cos(angles), np.zeros(rings), np.sin(angles)], axis=1)
    normals = np.cross(tangents, [0.0, 1.0, 0.0])
    around = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    ring = (
        np.cos(around)[None, :, None] * normals[:, None, :] + np.sin(around)[None, :, None] * np.array([0.0, 1.0, 0.0])
    ) * radius[:, None, None]
    vertices = (centres[:, None, :] + ring).reshape(-1, 3)
    faces = []
    for i in range(rings - 1):
        for j in range(sides):
            a, b = i * sides + j, i * sides + (j + 1) % sides
            c, d = a + sides, b + sides
            faces += [(a, b, d), (a, d, c)]
    start, end = len(vertices), len(vertices) + 1
    vertices = np.vstack([vertices, centres[0], centres[-1]])
    last = (rings - 1) * sides
    for j in range(sides):
        faces.append((start, (j + 1) % sides, j))
        faces.append((end, last + j, last + (j + 1) % sides))
    mesh = trimesh.Trimesh(vertices=vertices, faces=np.asarray(faces))
    mesh.fix_normals()
    mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])
    return mesh


#: The realistic set, by name.
SHAPES: dict[str, Callable[[], trimesh.Trimesh]] = {
    "mug": mug,
    "bowl": bowl,
    "bottle": bottle,
    "can": can,
    "box_with_hole": box_with_hole,
    "banana": banana,
}
