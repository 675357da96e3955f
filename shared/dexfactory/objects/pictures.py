"""What a user checks after an upload: the object's mesh, its convex collision parts and its fitted
superquadric, rendered side by side from the same view."""

from __future__ import annotations

import io

import mujoco
import numpy as np
import trimesh
from numpy.typing import NDArray
from PIL import Image, ImageDraw

from dexfactory.geometry.transforms import look_at, quat_from_matrix
from dexfactory.objects.object_model import ObjectModel
from dexfactory.sim.render import FrameRenderer

#: One panel's side, pixels.
PANEL_PX = 256
_PART_COLOURS = np.array(
    [[0.90, 0.35, 0.25], [0.25, 0.60, 0.90], [0.35, 0.75, 0.35], [0.95, 0.75, 0.20], [0.65, 0.40, 0.85],
     [0.20, 0.75, 0.75], [0.90, 0.50, 0.70], [0.55, 0.55, 0.55]]
)  # fmt: skip
_TITLES = ("mesh", "collision parts", "fitted superquadric")


def _add_mesh(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, mesh: trimesh.Trimesh, rgba: list[float]) -> None:
    spec.add_mesh(name=name, uservert=mesh.vertices.flatten().tolist(), userface=mesh.faces.flatten().tolist())
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, rgba=rgba)


def object_panels(
    model: ObjectModel, rgba: tuple[float, float, float, float] | None = None, size_px: int = PANEL_PX
) -> NDArray[np.uint8]:
    """An RGB image (size, 3·size, 3): the mesh, the collision parts and the fitted superquadric."""
    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth = size_px
    spec.visual.global_.offheight = size_px
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    world = spec.worldbody
    world.add_light(pos=[0.0, -1.0, 2.0], dir=[0.0, 0.5, -1.0], diffuse=[0.6, 0.6, 0.6])
    bodies = [world.add_body(name=f"panel{i}") for i in range(3)]
    _add_mesh(spec, bodies[0], "mesh", model.mesh, list(rgba or (0.80, 0.32, 0.20, 1.0)))
    for i, part in enumerate(model.parts):
        _add_mesh(spec, bodies[1], f"part{i}", part, [*_PART_COLOURS[i % len(_PART_COLOURS)], 1.0])
    sq = world.add_body(
        name="panel2_sq", pos=model.fit.centre.tolist(), quat=quat_from_matrix(model.fit.rotation).tolist()
    )
    _add_mesh(spec, sq, "superquadric", model.fit.shape.mesh, [0.30, 0.50, 0.85, 1.0])
    radius = float(np.linalg.norm(model.mesh.extents)) / 2.0
    eye = np.array([1.6, -2.2, 1.4]) * radius
    spec.worldbody.add_camera(
        name="view", pos=eye.tolist(), quat=quat_from_matrix(look_at(eye, np.zeros(3))).tolist(), fovy=40.0
    )
    compiled = spec.compile()
    data = mujoco.MjData(compiled)
    renderer = FrameRenderer(size_px, size_px)
    panels = []
    try:
        for shown in range(3):
            compiled.geom_rgba[:, 3] = 0.0
            for g in range(compiled.ngeom):
                body = compiled.body(compiled.geom_bodyid[g]).name
                if body.startswith(f"panel{shown}"):
                    compiled.geom_rgba[g, 3] = 1.0
            mujoco.mj_forward(compiled, data)
            panels.append(_titled(renderer.render(compiled, data, "view"), _TITLES[shown]))
    finally:
        renderer.close()
    return np.concatenate(panels, axis=1)


def _titled(image: NDArray[np.uint8], text: str) -> NDArray[np.uint8]:
    pil = Image.fromarray(image)
    ImageDraw.Draw(pil).text((6, 4), text, fill=(255, 255, 255))
    return np.asarray(pil)


def png_bytes(image: NDArray[np.uint8]) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", optimize=True)
    return buffer.getvalue()
