"""A partial cloud from the factory's own depth render fits the superquadric in the scene."""

import numpy as np
from dexfactory.config import RandomizationConfig, SimConfig
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.objects.depth_cloud import camera_cloud
from dexfactory.objects.superquadric_fit import fit_superquadric
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.params import SkillParams

from tests.objects.test_superquadric_fit import _errors

SHAPES = [ShapeParams(0.03, 0.045, 0.06, 0.5, 1.0), ShapeParams(0.04, 0.03, 0.05, 1.2, 0.4)]


def test_the_cameras_depth_views_of_the_scene_fit_its_object_within_the_partial_targets() -> None:
    sim = GraspSimulation(SimConfig(randomization=RandomizationConfig.off()))
    errors = []
    for shape in SHAPES:
        sim.reset(shape, SkillParams(), np.random.default_rng(0))
        scene, data = sim.scene, sim.data
        body = scene.index.object_body
        for camera in ("left", "overview", "closeup"):
            points = camera_cloud(scene.model, data, camera, scene.index.object_geom, noise_m=0.001,
                                  rng=np.random.default_rng(1))  # fmt: skip
            assert len(points) > 300, camera
            # The points lie on the object's surface (within the noise), seen from one side.
            local = (points - data.xpos[body]) @ data.xmat[body].reshape(3, 3)
            assert np.median(np.abs(shape.implicit(local))) < 0.1, camera
            viewpoint = data.cam_xpos[scene.index.cameras[camera]]
            errors.append(_errors(shape, fit_superquadric(points, viewpoint=viewpoint).shape))
    axis, eps = np.median([a for a, _ in errors]), np.median([e for _, e in errors])
    assert axis < 0.10 and eps < 0.25, errors
    assert max(a for a, _ in errors) < 0.2, errors
