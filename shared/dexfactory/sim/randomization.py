"""Domain randomization: one draw per episode, applied to the compiled model and the initial state.

The object's density is drawn here too (from ``SceneConfig``): it is physics, but like the rest of a draw
it is written into the compiled model per episode.

A draw is plain data (recorded in each episode's metadata), so a dataset says exactly what every episode
saw. Nothing here recompiles: colours, materials, lights and cameras are model arrays.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from dexfactory.config import RandomizationConfig
from dexfactory.distributions import Distribution
from dexfactory.geometry.mesh_object import GraspedObject, MeshObject
from dexfactory.geometry.transforms import quat_from_matrix, rot_x, rot_y, rot_z
from dexfactory.sim.scene import NOMINAL_OBJECT_RGBA, NOMINAL_TABLE_RGBA, REFERENCE_DENSITY_KG_M3, Scene

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RandomizationDraw:
    """The values of one episode's randomization. Angles in degrees, lengths in metres."""

    object_x_m: float
    object_y_m: float
    object_yaw_deg: float
    standing: bool
    object_rgba: tuple[float, float, float, float]
    object_material: int  # index into scene.OBJECT_MATERIALS
    table_rgba: tuple[float, float, float, float]
    light_intensity_scale: float
    light_offset_m: tuple[float, float, float]
    camera_offset_m: tuple[float, float, float]
    camera_rotation_deg: tuple[float, float, float]
    object_density_kg_m3: float

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    def object_rotation(self, obj: GraspedObject) -> FloatArray:
        """Initial object orientation: a superquadric standing on its a3 axis, or lying with a3 horizontal in
        its stable rest (``resting_roll_deg``); a mesh object as its job's pose says (``MeshObject.standing``:
        as the file stands it, else its most stable lying rest pose), whatever the draw's ``standing``."""
        if isinstance(obj, MeshObject):
            base = np.eye(3) if obj.standing else obj.lying_rotation
        else:
            base = np.eye(3) if self.standing else _lying(resting_roll_deg(obj.mesh.vertices))
        result: FloatArray = rot_z(math.radians(self.object_yaw_deg)) @ base
        return result


def _lying(roll_deg: float) -> FloatArray:
    """The object rolled about its a3 axis by ``roll_deg``, then laid down with a3 horizontal."""
    result: FloatArray = rot_x(math.pi / 2) @ rot_z(math.radians(roll_deg))
    return result


def resting_roll_deg(vertices: FloatArray, tolerance_m: float = 1e-4) -> float:
    """The roll about a3 (whole degrees, 0–179) at which the lying object's centre sits lowest above the
    table, for its mesh ``vertices`` in the object frame (metres): the pose it comes to rest in.

    With a2 always vertical a diamond-shaped object would balance on an edge and a narrow, tall one stand on
    its narrow side, both toppling at the first finger's touch. Of rolls within ``tolerance_m`` of the
    lowest, the smallest is taken, so symmetric shapes keep their a2 axis up.
    """
    lowest_deg, lowest_m = 0, math.inf
    for deg in range(180):
        height_m = -float(np.min((vertices @ _lying(deg).T)[:, 2]))
        if height_m < lowest_m - tolerance_m:
            lowest_deg, lowest_m = deg, height_m
    return float(lowest_deg)


def _one(dist: object, rng: np.random.Generator) -> float:
    return float(dist.sample(rng, 1)[0])  # type: ignore[attr-defined]


def draw(config: RandomizationConfig, density_kg_m3: Distribution, rng: np.random.Generator) -> RandomizationDraw:
    """Sample one episode's randomization and the object's density (``SceneConfig.object_density_kg_m3``).
    The order of draws is fixed, so a seed reproduces it."""
    x, y, yaw = _one(config.object_x_m, rng), _one(config.object_y_m, rng), _one(config.object_yaw_deg, rng)
    standing = bool(rng.uniform() < config.standing_prob)
    hsv = rng.uniform([0.0, 0.35, 0.35], [1.0, 0.95, 1.0])
    object_rgba = _hsv_to_rgba(*hsv) if config.object_colour else NOMINAL_OBJECT_RGBA
    material = int(rng.integers(0, 3)) if config.object_texture else 0
    table_hsv = rng.uniform([0.0, 0.0, 0.25], [1.0, 0.5, 0.85])
    table_rgba = _hsv_to_rgba(*table_hsv) if config.table_colour else NOMINAL_TABLE_RGBA
    light = _one(config.light_intensity_scale, rng)
    light_offset = tuple(_one(config.light_position_jitter_m, rng) for _ in range(3))
    cam_offset = tuple(_one(config.camera_position_jitter_m, rng) for _ in range(3))
    cam_rot = tuple(_one(config.camera_rotation_jitter_deg, rng) for _ in range(3))
    density = _one(density_kg_m3, rng)
    return RandomizationDraw(
        object_x_m=x,
        object_y_m=y,
        object_yaw_deg=yaw,
        standing=standing,
        object_rgba=object_rgba,
        object_material=material,
        table_rgba=table_rgba,
        light_intensity_scale=light,
        light_offset_m=light_offset,  # type: ignore[arg-type]
        camera_offset_m=cam_offset,  # type: ignore[arg-type]
        camera_rotation_deg=cam_rot,  # type: ignore[arg-type]
        object_density_kg_m3=density,
    )


def _hsv_to_rgba(h: float, s: float, v: float) -> tuple[float, float, float, float]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (round(r, 6), round(g, 6), round(b, 6), 1.0)


def apply_appearance(scene: Scene, d: RandomizationDraw) -> None:
    """Write colours, material, lights and camera poses of a draw into the scene's model."""
    m, idx = scene.model, scene.index
    material = int(idx.object_materials[d.object_material])
    m.geom_matid[idx.object_geom] = material
    m.mat_rgba[material] = d.object_rgba
    m.mat_rgba[idx.table_material] = d.table_rgba
    m.light_diffuse[:] = scene.nominal_light_diffuse * d.light_intensity_scale
    m.light_pos[:] = scene.nominal_light_pos
    m.light_pos[idx.lights[0]] += np.asarray(d.light_offset_m)
    jitter = quat_from_matrix(
        rot_z(math.radians(d.camera_rotation_deg[2]))
        @ rot_y(math.radians(d.camera_rotation_deg[1]))
        @ rot_x(math.radians(d.camera_rotation_deg[0]))
    )
    for cam in range(m.ncam):
        m.cam_pos[cam] = scene.nominal_cam_pos[cam] + np.asarray(d.camera_offset_m)
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, scene.nominal_cam_quat[cam], jitter)
        m.cam_quat[cam] = q


def apply_physics(scene: Scene, d: RandomizationDraw) -> None:
    """Write the draw's object density into the model (a library object's own, where its tenant gave one):
    mass and inertia scale with it (uniform density)."""
    own = scene.shape.density_kg_m3 if isinstance(scene.shape, MeshObject) else None
    scale = (own if own is not None else d.object_density_kg_m3) / REFERENCE_DENSITY_KG_M3
    body = scene.index.object_body
    scene.model.body_mass[body] = scene.nominal_object_mass_kg * scale
    scene.model.body_inertia[body] = scene.nominal_object_inertia * scale


def place_object(scene: Scene, data: mujoco.MjData, d: RandomizationDraw) -> None:
    """Put the object on the table at the draw's position and orientation, just above the surface."""
    R = d.object_rotation(scene.shape)
    lowest = float(np.min((scene.shape.mesh.vertices @ R.T)[:, 2]))
    adr = scene.index.object_qpos
    data.qpos[adr : adr + 3] = [d.object_x_m, d.object_y_m, -lowest + 0.002]
    data.qpos[adr + 3 : adr + 7] = quat_from_matrix(R)
    data.qvel[scene.index.object_dof : scene.index.object_dof + 6] = 0.0
