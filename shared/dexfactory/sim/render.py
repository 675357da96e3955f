"""Offscreen RGB rendering that survives model changes.

Each renderer owns one OpenGL context (EGL or OSMesa through ``MUJOCO_GL``) and one MuJoCo render
context. Scenes of different shapes differ only in the object mesh, so switching scenes re-uploads that
mesh instead of rebuilding the render context (every hand mesh and texture). Shadows and reflections are
off unless asked for: on the CPU they cost far more than the rest of a frame (``bench/sim.py`` measures).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from dexfactory.config import RenderConfig

MAX_SIZE = 1024


class FrameRenderer:
    """Renders named cameras of whatever model it is handed, at a fixed image size."""

    def __init__(self, width: int = 128, height: int = 128, *, shadows: bool = False, multisamples: int = 4) -> None:
        if not (16 <= width <= MAX_SIZE and 16 <= height <= MAX_SIZE):
            raise ValueError(f"image size must be within 16..{MAX_SIZE} pixels, got {width}x{height}")
        from mujoco import gl_context

        self.width, self.height, self.shadows, self.multisamples = width, height, shadows, multisamples
        self._gl = gl_context.GLContext(MAX_SIZE, MAX_SIZE)
        self._gl.make_current()
        self._model: mujoco.MjModel | None = None
        self._mjr: mujoco.MjrContext | None = None
        self._scene: mujoco.MjvScene | None = None
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._perturb = mujoco.MjvPerturb()
        self._viewport = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.zeros((height, width, 3), dtype=np.uint8)
        self.context_builds = 0
        self.mesh_uploads = 0

    def _bind(self, model: mujoco.MjModel) -> None:
        if model is self._model:
            return
        self._gl.make_current()
        if self._model is not None and self._mjr is not None and _same_assets_but_meshes(self._model, model):
            # Scenes of different shapes differ only in the object's mesh: upload that instead of rebuilding
            # the whole context (every hand mesh and texture).
            for mesh_id in _changed_meshes(self._model, model):
                mujoco.mjr_uploadMesh(model, self._mjr, mesh_id)
            self._model = model
            self.mesh_uploads += 1
            return
        # The context takes its anti-aliasing from the model: set this renderer's, leave the model as it was.
        samples, model.vis.quality.offsamples = model.vis.quality.offsamples, self.multisamples
        try:
            self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50)
        finally:
            model.vis.quality.offsamples = samples
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self.shadows
        self._model = model
        self.context_builds += 1

    def render(self, model: mujoco.MjModel, data: mujoco.MjData, camera: int | str) -> NDArray[np.uint8]:
        """An (H, W, 3) uint8 image from a fixed camera (id or name). Returns a new array."""
        self._gl.make_current()  # another renderer in this process may have made its context current
        self._bind(model)
        assert self._scene is not None and self._mjr is not None
        cam_id = camera if isinstance(camera, int) else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise ValueError(f"no camera {camera!r} in the model")
        self._camera.fixedcamid = cam_id
        mujoco.mjv_updateScene(
            model, data, self._option, self._perturb, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        mujoco.mjr_render(self._viewport, self._scene, self._mjr)
        mujoco.mjr_readPixels(self._rgb, None, self._viewport, self._mjr)
        return np.flipud(self._rgb).copy()

    def close(self) -> None:
        self._mjr = None
        self._scene = None
        self._model = None
        self._gl.free()


def _same_assets_but_meshes(a: mujoco.MjModel, b: mujoco.MjModel) -> bool:
    """Whether a render context built for ``a`` serves ``b`` once changed mesh vertices are re-uploaded."""
    return bool(
        a.ngeom == b.ngeom and a.nmesh == b.nmesh and a.ntex == b.ntex and a.nmat == b.nmat
        and a.nskin == b.nskin and a.nhfield == b.nhfield and a.nflex == b.nflex
        and np.array_equal(a.mesh_vertnum, b.mesh_vertnum) and np.array_equal(a.mesh_facenum, b.mesh_facenum)
        and np.array_equal(a.tex_width, b.tex_width) and np.array_equal(a.tex_height, b.tex_height)
    )  # fmt: skip


def _changed_meshes(a: mujoco.MjModel, b: mujoco.MjModel) -> list[int]:
    changed = []
    for i in range(b.nmesh):
        adr, num = int(b.mesh_vertadr[i]), int(b.mesh_vertnum[i])
        if not np.array_equal(a.mesh_vert[adr : adr + num], b.mesh_vert[adr : adr + num]):
            changed.append(i)
    return changed


def renderer_for(render: RenderConfig) -> FrameRenderer | None:
    """The renderer a render config asks for (None when rendering is off)."""
    if not render.enabled:
        return None
    return FrameRenderer(render.width, render.height, shadows=render.shadows, multisamples=render.multisamples)
