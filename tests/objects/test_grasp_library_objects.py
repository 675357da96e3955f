"""The simulator grasps a library object as it grasps a superquadric: through its convex parts, weighed as
its closed mesh, placed in its rest pose, with the fingertips' contacts read on every part."""

import numpy as np
import pytest
from dexfactory.config import RandomizationConfig, SimConfig
from dexfactory.objects.object_file import ObjectFile
from dexfactory.objects.object_model import build_object_model, mesh_object
from dexfactory.objects.shapes import can, mug
from dexfactory.sim.rollout import rollout
from dexfactory.sim.scene import REFERENCE_DENSITY_KG_M3
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.params import SkillParams

TOP_DOWN = SkillParams(elevation_deg=90.0, azimuth_deg=0.0)


def _object(make, **kwargs):
    model = build_object_model(ObjectFile("stl", mesh=make()), make.__name__).model
    return mesh_object(model, object_id="obj-000000000001-00000001", content_sha256="0" * 64, model_id="0" * 16,
                       **kwargs)  # fmt: skip


@pytest.fixture(scope="module")
def sim() -> GraspSimulation:
    return GraspSimulation(SimConfig(randomization=RandomizationConfig.off()))


def test_a_mug_is_collided_through_its_parts_and_weighed_as_its_mesh(sim: GraspSimulation) -> None:
    obj = _object(mug, standing=True)
    scene = sim.load(obj)
    m, idx = scene.model, scene.index
    assert int(idx.object_collides.sum()) == len(obj.parts) > 1
    assert m.geom_contype[idx.object_geom] == 0 and not idx.object_collides[idx.object_geom]  # seen, not collided
    assert m.body_mass[idx.object_body] == pytest.approx(REFERENCE_DENSITY_KG_M3 * obj.mesh.volume, rel=1e-6)


def test_the_reference_skill_lifts_a_can_and_its_fingertips_touch_its_parts(sim: GraspSimulation) -> None:
    ep = rollout(sim, _object(can, standing=True), TOP_DOWN, seed=0)
    assert ep.success, ep.verdict
    assert ep.contacts[-1].sum() >= 3
    again = rollout(sim, _object(can, standing=True), TOP_DOWN, seed=0)
    np.testing.assert_array_equal(ep.state, again.state)  # a fixed seed reproduces the episode exactly


def test_scale_and_pose_are_the_objects_own(sim: GraspSimulation) -> None:
    small, large = _object(can, scale=0.8), _object(can, scale=1.2)
    assert large.mesh.extents == pytest.approx(small.mesh.extents * 1.5)
    assert large.a3 == pytest.approx(small.a3 * 1.5) and large.eps1 == small.eps1
    assert large != small and hash(large) != hash(small)
    lying = _object(can)
    sim.reset(lying, TOP_DOWN, np.random.default_rng(0))
    R = sim.data.xmat[sim.scene.index.object_body].reshape(3, 3)
    assert abs(R[2, 2]) < 0.2  # the can's axis is horizontal: it lies on its side
    standing = _object(can, standing=True)
    sim.reset(standing, TOP_DOWN, np.random.default_rng(0))
    assert sim.data.xmat[sim.scene.index.object_body].reshape(3, 3)[2, 2] > 0.99


def test_the_episode_record_names_the_object() -> None:
    record = _object(can, scale=1.1).to_dict()
    assert record["object_id"] == "obj-000000000001-00000001" and record["scale"] == 1.1
    assert {"a1", "a2", "a3", "eps1", "eps2", "content_sha256"} <= set(record)


def test_an_objects_own_density_and_friction_are_the_simulations() -> None:
    sim = GraspSimulation(SimConfig())  # randomization on: a density is drawn every episode
    model = build_object_model(ObjectFile("stl", mesh=can()), "can", density_kg_m3=400.0, friction=0.6).model
    obj = mesh_object(model, object_id="obj-000000000001-00000001", content_sha256="0" * 64, model_id="1" * 16)
    for seed in range(3):
        sim.reset(obj, TOP_DOWN, np.random.default_rng(seed))
        m, idx = sim.scene.model, sim.scene.index
        assert m.body_mass[idx.object_body] == pytest.approx(400.0 * obj.mesh.volume, rel=1e-6)
        assert np.all(m.geom_friction[idx.object_collides, 0] == 0.6)
    unstated = _object(can)  # no density given: the run's draw, as for a superquadric
    assert unstated.density_kg_m3 is None
    masses = set()
    for seed in range(3):
        sim.reset(unstated, TOP_DOWN, np.random.default_rng(seed))
        masses.add(round(float(sim.scene.model.body_mass[sim.scene.index.object_body]), 6))
    assert len(masses) == 3
