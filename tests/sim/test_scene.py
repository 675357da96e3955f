import mujoco
import numpy as np
import pytest
from dexfactory.config import RandomizationConfig, SceneConfig, SimConfig
from dexfactory.distributions import ObjectDistribution
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.sim.hand import HAND_INFO, hand_spec
from dexfactory.sim.observation import privileged_state, privileged_state_size, proprioception
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.params import SkillParams


def test_shadow_lite_has_four_fingers() -> None:
    full = hand_spec("shadow_hand").compile()
    lite = hand_spec("shadow_lite").compile()
    assert (full.nu, lite.nu) == (20, 16)
    assert mujoco.mj_name2id(lite, mujoco.mjtObj.mjOBJ_BODY, "rh_lfdistal") == -1
    assert mujoco.mj_name2id(lite, mujoco.mjtObj.mjOBJ_BODY, "rh_rfdistal") >= 0
    assert len(HAND_INFO["shadow_lite"].fingertips) == 4


def test_unknown_hand_is_refused() -> None:
    with pytest.raises(ValueError, match="choose one of shadow_hand, shadow_lite"):
        hand_spec("allegro")  # type: ignore[arg-type]


@pytest.mark.parametrize("standing_prob", [0.0, 1.0])
def test_every_sampled_shape_compiles_and_settles_on_the_table(standing_prob: float) -> None:
    shapes = ObjectDistribution().sample(np.random.default_rng(11), 8)
    config = SimConfig(randomization=RandomizationConfig(standing_prob=standing_prob))
    sim = GraspSimulation(config)
    for k, shape in enumerate(shapes):
        sim.reset(shape, SkillParams(), np.random.default_rng(k))
        assert sim.scene is not None and sim.data is not None
        d, idx = sim.data, sim.scene.index
        speed = np.linalg.norm(d.qvel[idx.object_dof : idx.object_dof + 3])
        assert speed < 0.05, f"{shape} still moving at {speed:.3f} m/s"
        R, p = sim.object_pose
        lowest = float(np.min((shape.mesh.vertices @ R.T + p)[:, 2]))
        assert -0.004 < lowest < 0.004, f"{shape} lowest point at {lowest:.4f} m, not on the table"
        assert 0.0 < p[2] <= shape.a3 + 1e-3
        assert abs(p[0]) < 0.1 and abs(p[1]) < 0.1


def test_scene_for_the_lite_hand_and_state_sizes() -> None:
    sim = GraspSimulation(SimConfig(scene=SceneConfig(hand="shadow_lite")))
    sim.reset(ShapeParams(0.03, 0.03, 0.07, 0.5, 0.5), SkillParams(), np.random.default_rng(0))
    reading = sim.contacts()
    assert reading.touching.shape == (4,)
    n_joints = len(sim.hand_joint_positions())
    assert privileged_state(sim, reading).shape == (privileged_state_size(4, n_joints),)
    # wrist 7 + finger joints (all but the two wrist joints) + 4 torques
    assert proprioception(sim).shape == (7 + n_joints - 2 + 4,)


def test_compiled_scenes_are_reused() -> None:
    sim = GraspSimulation(SimConfig())
    shape = ShapeParams(0.03, 0.03, 0.07, 1.0, 1.0)
    for k in range(3):
        sim.reset(shape, SkillParams(), np.random.default_rng(k))
    assert sim.cache.misses == 1 and sim.cache.hits == 2


@pytest.mark.parametrize(
    ("shape", "rest_height_m"),
    [
        # Narrow and tall across a3 (a2 > a1): it lies on its wide side, centre a1 above the table.
        (ShapeParams(a1=0.02, a2=0.04, a3=0.07, eps1=0.5, eps2=0.3), 0.02),
        # A diamond cross-section (ε2 = 2): it rests on a face, not balanced on an edge (a / √2 up).
        (ShapeParams(a1=0.03, a2=0.03, a3=0.07, eps1=0.5, eps2=2.0), 0.03 / np.sqrt(2)),
    ],
)
def test_a_lying_object_comes_to_rest_in_its_stable_pose(shape: ShapeParams, rest_height_m: float) -> None:
    config = SimConfig(randomization=RandomizationConfig.off())
    sim = GraspSimulation(config)
    sim.reset(shape, SkillParams(), np.random.default_rng(0))
    _, centre = sim.object_pose
    assert abs(centre[2] - rest_height_m) < 0.002, f"centre {centre[2]:.4f} m above the table, not {rest_height_m:.4f}"
