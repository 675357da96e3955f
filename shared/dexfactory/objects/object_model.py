"""A library object as the simulator takes it: the mesh it renders, the convex parts it collides with, its
mass properties, the poses it rests in, and the superquadric fitted to it (the residual policy's φ and what
p(φ) is fitted from).

The object's frame has its origin at the centre of mass and the file's axes. A point cloud has no surface to
simulate: its model is its fitted superquadric.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from dexfactory.geometry.mesh_object import MeshObject
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.objects.collision_model import CollisionModel, DecompositionSettings, decompose
from dexfactory.objects.object_file import ObjectFile, ObjectFileError
from dexfactory.objects.point_clouds import surface_cloud
from dexfactory.objects.repair import MeshRepair, repair_mesh
from dexfactory.objects.superquadric_fit import FitError, SuperquadricFit, fit_superquadric

FloatArray = NDArray[np.float64]

#: A library object's default density, kg/m³: the middle of generation's U[300, 1000] (as for evaluations).
DEFAULT_DENSITY_KG_M3 = 650.0
#: Surface points the superquadric is fitted to.
FIT_POINTS = 3000
#: Rest poses less likely than this (trimesh's quasi-static estimate) are dropped; at most MAX_REST_POSES kept.
MIN_REST_POSE_PROBABILITY = 0.005
MAX_REST_POSES = 64


@dataclass(frozen=True)
class ObjectModel:
    """:param mesh: the closed surface it renders, in the object frame (metres).
    :param parts: convex collision parts, same frame.
    :param mass_kg: its mass; ``inertia_kg_m2`` the 3×3 inertia about the centre of mass.
    :param rest_poses: rotations (N, 3, 3) from the object frame to a world frame in which it rests on a plane
        below it, with ``rest_probabilities`` (N,), summing to 1.
    :param fit: the superquadric fitted to its surface (object frame).
    :param stated_density_kg_m3: the density its tenant gave (or that its given mass makes); None: none was
        given, and a run draws one as for superquadrics (``mass_kg`` is then at ``DEFAULT_DENSITY_KG_M3``).
    :param friction: its sliding friction against the hand."""

    mesh: trimesh.Trimesh
    parts: tuple[trimesh.Trimesh, ...]
    mass_kg: float
    inertia_kg_m2: FloatArray
    rest_poses: FloatArray
    rest_probabilities: FloatArray
    fit: SuperquadricFit
    stated_density_kg_m3: float | None = None
    friction: float = 1.0

    @property
    def volume_m3(self) -> float:
        return float(self.mesh.volume)

    def to_npz(self) -> bytes:
        """The model as an ``.npz`` archive (what the store keeps; ``from_npz`` reads it back exactly)."""
        arrays: dict[str, Any] = {
            "mesh_vertices": self.mesh.vertices,
            "mesh_faces": self.mesh.faces,
            "mass_kg": np.float64(self.mass_kg),
            "inertia_kg_m2": self.inertia_kg_m2,
            "rest_poses": self.rest_poses,
            "rest_probabilities": self.rest_probabilities,
            "fit_shape": np.array([getattr(self.fit.shape, f) for f in ("a1", "a2", "a3", "eps1", "eps2")]),
            "fit_rotation": self.fit.rotation,
            "fit_centre": self.fit.centre,
            "fit_rms_error_m": np.float64(self.fit.rms_error_m),
            "fit_points": np.int64(self.fit.points),
            "parts": np.int64(len(self.parts)),
            "stated_density_kg_m3": np.float64(
                np.nan if self.stated_density_kg_m3 is None else self.stated_density_kg_m3
            ),
            "friction": np.float64(self.friction),
        }
        for i, part in enumerate(self.parts):
            arrays[f"part_{i}_vertices"] = part.vertices
            arrays[f"part_{i}_faces"] = part.faces
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        return buffer.getvalue()

    @classmethod
    def from_npz(cls, data: bytes) -> ObjectModel:
        with np.load(io.BytesIO(data), allow_pickle=False) as a:
            parts = tuple(
                trimesh.Trimesh(a[f"part_{i}_vertices"], a[f"part_{i}_faces"], process=False)
                for i in range(int(a["parts"]))
            )
            shape = ShapeParams(*(float(v) for v in a["fit_shape"]))
            fit = SuperquadricFit(
                shape=shape, rotation=a["fit_rotation"], centre=a["fit_centre"],
                rms_error_m=float(a["fit_rms_error_m"]), points=int(a["fit_points"]),
            )  # fmt: skip
            return cls(
                mesh=trimesh.Trimesh(a["mesh_vertices"], a["mesh_faces"], process=False),
                parts=parts,
                mass_kg=float(a["mass_kg"]),
                inertia_kg_m2=np.asarray(a["inertia_kg_m2"]),
                rest_poses=np.asarray(a["rest_poses"]),
                rest_probabilities=np.asarray(a["rest_probabilities"]),
                fit=fit,
                stated_density_kg_m3=None if np.isnan(a["stated_density_kg_m3"]) else float(a["stated_density_kg_m3"]),
                friction=float(a["friction"]),
            )


@dataclass(frozen=True)
class BuiltObject:
    """An object model and how it was made from its file (what the library's record reports)."""

    model: ObjectModel
    repair: MeshRepair | None
    collision: CollisionModel | None


def build_object_model(
    source: ObjectFile,
    name: str,
    *,
    density_kg_m3: float | None = None,
    mass_kg: float | None = None,
    friction: float = 1.0,
    decomposition: DecompositionSettings | None = None,
    seed: int = 0,
) -> BuiltObject:
    """The simulation model of a file's mesh or point cloud. Give ``mass_kg`` or ``density_kg_m3`` (not both;
    neither: ``DEFAULT_DENSITY_KG_M3``). Raises ``ObjectFileError`` (with what was measured) when the mesh cannot
    be repaired or the cloud cannot be fitted."""
    if density_kg_m3 is not None and mass_kg is not None:
        raise ObjectFileError("give the object's density or its mass, not both")
    rng = np.random.default_rng(seed)
    repair: MeshRepair | None = None
    collision: CollisionModel | None = None
    try:
        if source.mesh is not None:
            mesh, repair = repair_mesh(source.mesh, name)
            mesh.apply_translation(-mesh.center_mass)
            points, normals = surface_cloud(mesh, FIT_POINTS, rng)
            fit = fit_superquadric(points, normals, seed=seed)
            collision = decompose(mesh, decomposition)
            parts = collision.parts
        else:
            assert source.points is not None
            cloud_fit = fit_superquadric(source.points, source.normals, seed=seed)
            # The cloud's object is its superquadric: the shape at the origin of its own frame.
            mesh = cloud_fit.shape.mesh.copy()
            fit = SuperquadricFit(cloud_fit.shape, np.eye(3), np.zeros(3), cloud_fit.rms_error_m, cloud_fit.points)
            parts = (mesh,)
    except FitError as error:
        raise ObjectFileError(f"{name!r}: {error}") from error
    except ValueError as error:  # MeshRepairError
        raise ObjectFileError(str(error)) from error
    volume = float(mesh.volume)
    density = density_kg_m3 if density_kg_m3 is not None else (mass_kg / volume if mass_kg else DEFAULT_DENSITY_KG_M3)
    solid = mesh.copy()
    solid.density = density
    rest_poses, probabilities = _rest_poses(mesh, seed)
    model = ObjectModel(
        mesh=mesh,
        parts=parts,
        mass_kg=float(solid.mass),
        inertia_kg_m2=np.asarray(solid.moment_inertia, dtype=np.float64),
        rest_poses=rest_poses,
        rest_probabilities=probabilities,
        fit=fit,
        stated_density_kg_m3=density if (density_kg_m3 is not None or mass_kg is not None) else None,
        friction=friction,
    )
    return BuiltObject(model=model, repair=repair, collision=collision)


def _rest_poses(mesh: trimesh.Trimesh, seed: int) -> tuple[FloatArray, FloatArray]:
    transforms, probabilities = trimesh.poses.compute_stable_poses(mesh, n_samples=1, seed=seed)
    keep = np.argsort(-np.asarray(probabilities))[:MAX_REST_POSES]
    keep = keep[np.asarray(probabilities)[keep] >= MIN_REST_POSE_PROBABILITY]
    if len(keep) == 0:
        return np.eye(3)[None], np.ones(1)
    p = np.asarray(probabilities, dtype=np.float64)[keep]
    return np.asarray(transforms)[keep, :3, :3], p / p.sum()


def mesh_object(
    model: ObjectModel,
    *,
    object_id: str,
    content_sha256: str,
    model_id: str,
    scale: float = 1.0,
    standing: bool = False,
) -> MeshObject:
    """The model as the simulator grasps it, scaled by ``scale`` (about its centre of mass)."""
    mesh = model.mesh.copy()
    mesh.apply_scale(scale)  # type: ignore[no-untyped-call]
    parts = []
    for part in model.parts:
        scaled = part.copy()
        scaled.apply_scale(scale)  # type: ignore[no-untyped-call]
        parts.append(scaled)
    fit = model.fit.shape
    superquadric = ShapeParams(fit.a1 * scale, fit.a2 * scale, fit.a3 * scale, fit.eps1, fit.eps2)
    return MeshObject(
        object_id=object_id, content_sha256=content_sha256, model_id=model_id, scale=scale, mesh=mesh,
        parts=tuple(parts), superquadric=superquadric, rest_poses=model.rest_poses, standing=standing,
        density_kg_m3=model.stated_density_kg_m3, friction=model.friction,
    )  # fmt: skip
