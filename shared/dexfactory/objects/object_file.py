"""Reading a tenant's object file: a mesh (OBJ, STL, PLY, GLB/glTF, OFF) or a point cloud (PLY without faces,
``.npy``/``.npz`` N×3 with optional normals), in the units the user names, checked before anything uses it.

Every refusal is an ``ObjectFileError`` whose message says what was measured and how to fix it; one that is
too large (faces, points) is an ``ObjectTooLargeError`` (the API's 413).
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from enum import StrEnum
from pathlib import PurePosixPath
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

MESH_FORMATS = ("obj", "stl", "ply", "glb", "gltf", "off")
CLOUD_FORMATS = ("npy", "npz")
#: Most faces a mesh file may have (a scan larger than this should be decimated before upload).
MAX_FACES = 200_000
#: Most points a cloud may have.
MAX_POINTS = 1_000_000
#: What the hand can pick up, metres: the object's largest extent within this range.
GRASPABLE_EXTENT_M = (0.02, 0.35)


class Units(StrEnum):
    """The length unit of a file's coordinates."""

    m = "m"
    cm = "cm"
    mm = "mm"

    @property
    def metres(self) -> float:
        return {"m": 1.0, "cm": 0.01, "mm": 0.001}[self.value]


class ObjectFileError(ValueError):
    """The file cannot become an object; the message names what was measured."""


class ObjectTooLargeError(ObjectFileError):
    """The file has more faces or points than an object may have."""


@dataclass(frozen=True)
class ObjectFile:
    """What a file holds, in metres: a mesh, or points (with normals when the file had them)."""

    format: str
    mesh: trimesh.Trimesh | None = None
    points: FloatArray | None = None
    normals: FloatArray | None = None
    colour_rgba: tuple[float, float, float, float] | None = None

    @property
    def kind(self) -> str:
        return "mesh" if self.mesh is not None else "point_cloud"

    @property
    def extents_m(self) -> FloatArray:
        if self.mesh is not None:
            return np.asarray(self.mesh.extents, dtype=np.float64)
        assert self.points is not None
        return np.asarray(np.ptp(self.points, axis=0), dtype=np.float64)


def file_format(filename: str) -> str:
    """The format a file name's extension names; an ``ObjectFileError`` for any other."""
    suffix = PurePosixPath(filename).suffix.lower().lstrip(".")
    if suffix not in MESH_FORMATS + CLOUD_FORMATS:
        raise ObjectFileError(
            f"{filename!r}: unknown object file type {suffix or '(none)'!r}; meshes are "
            f"{', '.join(MESH_FORMATS)} and point clouds ply (no faces), npy or npz"
        )
    return suffix


def read_object_file(data: bytes, filename: str, units: Units | str = Units.m) -> ObjectFile:
    """The mesh or point cloud in ``data`` (the content of ``filename``), scaled from ``units`` to metres."""
    fmt = file_format(filename)
    scale = Units(units).metres
    if not data:
        raise ObjectFileError(f"{filename!r} is empty")
    if fmt in CLOUD_FORMATS:
        points, normals = _read_array_cloud(data, fmt, filename)
        return _checked_cloud(fmt, points * scale, normals, filename, Units(units))
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=fmt, process=False)
    except Exception as error:  # trimesh raises whatever its parser hits: the content is not this format
        raise ObjectFileError(
            f"{filename!r} is not a readable {fmt.upper()} file ({type(error).__name__}: {error})"
        ) from error
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        loaded = trimesh.util.concatenate(meshes) if meshes else trimesh.PointCloud(np.zeros((0, 3)))  # type: ignore[no-untyped-call]
    if isinstance(loaded, trimesh.PointCloud) and fmt == "ply":  # a PLY of vertices alone is a scan's cloud
        normals = loaded.metadata.get("vertex_normals") if loaded.metadata else None
        return _checked_cloud(fmt, np.asarray(loaded.vertices, float) * scale, normals, filename, Units(units))
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ObjectFileError(f"{filename!r} holds no triangles: nothing to build an object from")
    if len(loaded.faces) > MAX_FACES:
        raise ObjectTooLargeError(
            f"{filename!r} has {len(loaded.faces):,} faces, more than the {MAX_FACES:,} an object may have: "
            "decimate it first (a collision model needs far fewer)"
        )
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise ObjectFileError(f"{filename!r}: {int(bad.sum())} of {len(vertices)} vertices are not finite (NaN/inf)")
    colour = _mean_colour(loaded)
    mesh = trimesh.Trimesh(vertices=vertices * scale, faces=np.asarray(loaded.faces), process=False)
    mesh.visual = loaded.visual  # the file's own colours or texture, for rendering
    _check_extents(mesh.extents, filename, Units(units))
    return ObjectFile(format=fmt, mesh=mesh, colour_rgba=colour)


def _read_array_cloud(data: bytes, fmt: str, filename: str) -> tuple[FloatArray, FloatArray | None]:
    try:
        if fmt == "npy":
            array = np.load(io.BytesIO(data), allow_pickle=False)
            return _split_columns(np.asarray(array), filename)
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            if "points" not in archive:
                raise ObjectFileError(
                    f"{filename!r}: an npz point cloud needs a 'points' array (N×3) and may have 'normals'; "
                    f"it has {sorted(archive.files)}"
                )
            normals = np.asarray(archive["normals"], float) if "normals" in archive else None
            points = np.asarray(archive["points"])
            if points.ndim != 2 or points.shape[1] != 3:
                raise ObjectFileError(f"{filename!r}: 'points' must be N×3, got shape {points.shape}")
            return points.astype(np.float64), normals
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as error:
        if isinstance(error, ObjectFileError):
            raise
        raise ObjectFileError(f"{filename!r} is not a readable {fmt} array file ({error})") from error


def _split_columns(array: NDArray[np.generic], filename: str) -> tuple[FloatArray, FloatArray | None]:
    if array.ndim != 2 or array.shape[1] not in (3, 6) or not np.issubdtype(array.dtype, np.number):
        raise ObjectFileError(
            f"{filename!r}: a point cloud array must be N×3 (x, y, z) or N×6 (with normals), got shape "
            f"{array.shape} of {array.dtype}"
        )
    values = array.astype(np.float64)
    return values[:, :3], (values[:, 3:] if array.shape[1] == 6 else None)


def _checked_cloud(fmt: str, points: FloatArray, normals: object, filename: str, units: Units) -> ObjectFile:
    if len(points) > MAX_POINTS:
        raise ObjectTooLargeError(
            f"{filename!r} has {len(points):,} points, more than the {MAX_POINTS:,} a cloud may have: subsample it"
        )
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise ObjectFileError(f"{filename!r}: {int(bad.sum())} of {len(points)} points are not finite (NaN/inf)")
    normal_array: FloatArray | None = None
    if normals is not None:
        normal_array = np.asarray(normals, dtype=np.float64)
        if normal_array.shape != points.shape or not np.isfinite(normal_array).all():
            raise ObjectFileError(
                f"{filename!r}: normals must be finite and match the points' shape {points.shape}, "
                f"got {normal_array.shape}"
            )
        length = np.linalg.norm(normal_array, axis=1, keepdims=True)
        normal_array = normal_array / np.where(length > 0, length, 1.0)
    if len(points):
        _check_extents(np.ptp(points, axis=0), filename, units)
    return ObjectFile(format=fmt, points=points, normals=normal_array)


def _check_extents(extents_m: FloatArray, filename: str, units: Units) -> None:
    low, high = GRASPABLE_EXTENT_M
    largest = float(np.max(extents_m))
    if low <= largest <= high:
        return
    in_file = np.asarray(extents_m) / units.metres
    hint = ""
    for other in Units:
        if other != units and low <= float(np.max(in_file)) * other.metres <= high:
            hint = f"; did you mean units={other.value}?"
            break
    shown = " × ".join(f"{e:.4g}" for e in extents_m)
    raise ObjectFileError(
        f"{filename!r} measures {shown} m (units={units.value}): its largest extent must be within "
        f"{low:g}–{high:g} m for the hand to grasp it{hint}"
    )


def _mean_colour(mesh: trimesh.Trimesh) -> tuple[float, float, float, float] | None:
    """The file's colour when it has one (face or vertex colours, or a material's main colour)."""
    visual: Any = mesh.visual
    if visual is None:
        return None
    try:
        if visual.kind in ("face", "vertex"):
            rgba = np.asarray(visual.face_colors if visual.kind == "face" else visual.vertex_colors, float)
            if len(rgba):
                mean = rgba.mean(axis=0) / 255.0
                return (float(mean[0]), float(mean[1]), float(mean[2]), 1.0)
        if visual.kind == "texture" and getattr(visual, "material", None) is not None:
            main = np.asarray(visual.material.main_color, dtype=np.float64) / 255.0
            return (float(main[0]), float(main[1]), float(main[2]), 1.0)
    except (AttributeError, ValueError):
        return None
    return None
