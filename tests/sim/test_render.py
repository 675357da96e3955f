import mujoco
import numpy as np
from dexfactory.config import SceneConfig
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.scene import SceneCache


def _scene(cache: SceneCache, shape: ShapeParams):  # type: ignore[no-untyped-def]
    scene = cache.get(shape, SceneConfig())
    mujoco.mj_forward(scene.model, scene.data)
    return scene


def test_switching_shapes_reuses_the_render_context_and_renders_the_same_pixels() -> None:
    cache = SceneCache()
    a = _scene(cache, ShapeParams(0.03, 0.03, 0.08, 1.0, 1.0))
    b = _scene(cache, ShapeParams(0.05, 0.02, 0.06, 0.2, 1.8))
    expected_b = FrameRenderer(96, 96).render(b.model, b.data, "closeup")
    renderer = FrameRenderer(96, 96)
    expected_a = renderer.render(a.model, a.data, "closeup")
    np.testing.assert_array_equal(renderer.render(b.model, b.data, "closeup"), expected_b)
    np.testing.assert_array_equal(renderer.render(a.model, a.data, "closeup"), expected_a)  # and back
    assert renderer.context_builds == 1 and renderer.mesh_uploads == 2
    assert np.abs(expected_a.astype(int) - expected_b).max() > 50  # the two shapes do look different


def test_multisamples_set_the_renderers_antialiasing_and_leave_the_model_as_it_was() -> None:
    scene = _scene(SceneCache(), ShapeParams(0.04, 0.03, 0.05, 0.5, 0.5))
    smooth = FrameRenderer(96, 96).render(scene.model, scene.data, "closeup")
    hard = FrameRenderer(96, 96, multisamples=0).render(scene.model, scene.data, "closeup")
    assert scene.model.vis.quality.offsamples == 4
    edges = np.any(smooth != hard, axis=2)
    assert 0.005 < edges.mean() < 0.3  # only the edges differ
    np.testing.assert_array_equal(FrameRenderer(96, 96).render(scene.model, scene.data, "closeup"), smooth)
