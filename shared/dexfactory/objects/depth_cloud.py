"""What one of the factory's cameras sees of the object, as a point cloud: depth rendered from the scene,
kept where the segmentation says the object is, deprojected through the camera's pinhole model. A partial
view, as a team's depth camera gives one."""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def camera_cloud(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    camera: str,
    geom: int,
    *,
    size_px: int = 256,
    noise_m: float = 0.0,
    rng: np.random.Generator | None = None,
) -> FloatArray:
    """World points (N, 3, metres) of ``geom`` seen from ``camera`` at ``size_px`` square, with Gaussian depth
    noise of ``noise_m``."""
    cam = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera))
    if cam < 0:
        raise ValueError(f"no camera {camera!r} in the model")
    with mujoco.Renderer(model, size_px, size_px) as renderer:
        renderer.enable_depth_rendering()
        renderer.update_scene(data, camera)
        depth = np.asarray(renderer.render(), dtype=np.float64)
        renderer.disable_depth_rendering()
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera)
        segmentation = renderer.render()
    on_object = (segmentation[..., 0] == geom) & (segmentation[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
    v, u = np.nonzero(on_object)
    d = depth[v, u]
    if noise_m > 0:
        d = d + (rng or np.random.default_rng()).normal(0.0, noise_m, d.shape)
    focal = 0.5 * size_px / np.tan(np.radians(model.cam_fovy[cam]) / 2.0)
    centre = (size_px - 1) / 2.0
    # MuJoCo cameras look along −z with y up; image rows grow downwards.
    local = np.stack([(u - centre) / focal * d, -(v - centre) / focal * d, -d], axis=1)
    result: FloatArray = data.cam_xpos[cam] + local @ data.cam_xmat[cam].reshape(3, 3).T
    return result
