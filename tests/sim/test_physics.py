"""The scene's physics settings reach the compiled model, the arm's limits hold, and the shake judges grasps."""

import mujoco
import numpy as np
import pytest
from dexfactory.config import (
    RandomizationConfig,
    RenderConfig,
    SceneConfig,
    ShakeConfig,
    SimConfig,
    SuccessConfig,
    WristMotionConfig,
)
from dexfactory.distributions import Constant, Uniform
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.sim.grasp_task import GraspTask
from dexfactory.sim.scene import REFERENCE_DENSITY_KG_M3
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.sim.success_filter import success_filter
from dexfactory.sim.wrist_motion import WristMotion, limited_velocity
from dexfactory.skill.params import SkillParams
from dexfactory.skill.reference_trajectory import HandPose
from pydantic import ValidationError

BOX = ShapeParams(0.03, 0.03, 0.06, 0.2, 0.2)
TOP_DOWN = SkillParams(elevation_deg=90.0, azimuth_deg=0.0)


def _config(**scene: object) -> SimConfig:
    return SimConfig(
        scene=SceneConfig.model_validate(scene),
        randomization=RandomizationConfig.off(),
        render=RenderConfig(enabled=False),
    )


def test_drawn_density_sets_the_objects_mass_and_inertia() -> None:
    sim = GraspSimulation(_config(object_density_kg_m3={"low": 300.0, "high": 1000.0}))
    masses = []
    for seed in range(3):
        sim.reset(BOX, TOP_DOWN, np.random.default_rng(seed))
        assert sim.scene is not None and sim.draw is not None
        rho = sim.draw.object_density_kg_m3
        assert 300.0 <= rho <= 1000.0
        body = sim.scene.index.object_body
        volume_m3 = sim.scene.nominal_object_mass_kg / REFERENCE_DENSITY_KG_M3
        assert sim.scene.model.body_mass[body] == pytest.approx(rho * volume_m3)
        np.testing.assert_allclose(
            sim.scene.model.body_inertia[body], sim.scene.nominal_object_inertia * rho / REFERENCE_DENSITY_KG_M3
        )
        masses.append(float(sim.scene.model.body_mass[body]))
    assert len(set(masses)) == 3  # one compiled scene, three masses
    assert sim.cache.misses == 1


def test_a_density_number_is_a_constant_and_out_of_range_is_refused() -> None:
    assert SceneConfig.model_validate({"object_density_kg_m3": 400}).object_density_kg_m3 == Constant(value=400.0)
    assert SceneConfig().object_density_kg_m3 == Uniform(low=300.0, high=1000.0)  # packaged goods
    with pytest.raises(ValidationError, match="object_density_kg_m3"):
        SceneConfig.model_validate({"object_density_kg_m3": {"low": 100.0, "high": 6000.0}})


def test_the_tables_friction_is_the_object_table_contacts() -> None:
    sim = GraspSimulation(_config(table_friction=0.37, object_friction=1.2))
    sim.reset(BOX, TOP_DOWN, np.random.default_rng(0))
    assert sim.scene is not None and sim.data is not None
    idx, d = sim.scene.index, sim.data
    on_table = [
        d.contact[i]
        for i in range(d.ncon)
        if {int(d.contact.geom[i, 0]), int(d.contact.geom[i, 1])} == {idx.object_geom, idx.table_geom}
    ]
    assert on_table, "the settled object touches the table"
    assert all(c.friction[0] == pytest.approx(0.37) for c in on_table)
    assert sim.scene.model.geom_friction[idx.object_geom][0] == pytest.approx(1.2)  # the hand's contacts keep it


def test_the_wrist_target_never_exceeds_its_speed_and_acceleration() -> None:
    limits = WristMotionConfig()
    sim = GraspSimulation(_config())
    x0 = sim.reset(BOX, TOP_DOWN, np.random.default_rng(0)).x0
    assert sim.data is not None and sim.scene is not None
    mocap = sim.scene.index.mocap
    far = HandPose(R=x0.R, p=x0.p + np.array([0.25, -0.1, 0.05]), q=x0.q)  # a 27 cm jump asked in one step
    commands = [far] * 10 + [x0] * 10
    updates = sim.wrist_updates()
    dt = updates[0] * sim.config.scene.timestep_s
    # The limiter's path, update by update, beside the mocap target the simulation moved at each step's end.
    motion = WristMotion(limits)
    motion.reset(x0.R, x0.p)
    path, at_step_end = [motion.p.copy()], []
    for command in commands:
        sim.step(command)
        at_step_end.append(sim.data.mocap_pos[mocap].copy())
        left = len(updates) * dt
        for _ in updates:
            motion.advance(command.R, command.p, dt, left)
            left -= dt
            path.append(motion.p.copy())
    speeds = np.linalg.norm(np.diff(path, axis=0), axis=1) / dt
    accels = np.linalg.norm(np.diff(np.diff(path, axis=0), axis=0), axis=1) / dt**2
    assert speeds.max() <= limits.speed_m_s + 1e-9
    assert speeds.max() > 0.9 * limits.speed_m_s  # the jump was limited, not made
    assert accels.max() <= limits.accel_m_s2 + 1e-6
    np.testing.assert_allclose(path[-1], x0.p, atol=1e-3)  # and it came back
    np.testing.assert_allclose(np.array(at_step_end), np.array(path[len(updates) :: len(updates)]), atol=1e-12)


def test_limited_velocity_brakes_to_stop_at_the_target() -> None:
    v = np.zeros(3)
    p = np.zeros(3)
    goal = np.array([0.05, 0.0, 0.0])
    for k in range(100):
        v = limited_velocity(goal - p, v, max(0.01, 0.5 - k * 0.01), 0.01, 0.5, 4.0)
        p = p + v * 0.01
        assert p[0] <= goal[0] + 1e-3  # no overshoot past the goal
    np.testing.assert_allclose(p, goal, atol=1e-4)


def _top_down_grasp(config: SimConfig, object_solref_timeconst_s: float | None = None) -> GraspTask:
    """The reference skill's top-down grasp of BOX, run to the end of the episode. With a solref time
    constant for the object (MuJoCo's default is 0.02 s) its contacts with the hand are that soft: the
    object's contact priority is above the hand's, so its solref sets them."""
    task = GraspTask(GraspSimulation(config))
    task.reset(BOX, TOP_DOWN, 0)
    if object_solref_timeconst_s is not None:
        assert task.sim.scene is not None
        task.sim.scene.model.geom_solref[task.sim.scene.index.object_geom] = (object_solref_timeconst_s, 1.0)
    while not task.done:
        task.step(task.command())
    return task


def test_the_shake_rejects_an_object_held_only_by_a_marginal_grip() -> None:
    """Friction 0.15 on a light box: enough for the static hold (the lift and hold pass), not for the shake."""
    config = _config(object_friction=0.15, object_density_kg_m3=300.0)
    task = _top_down_grasp(config)
    success = config.success
    held = success_filter(task.lift_m, task.object_in_palm_m, 10.0, success, lift_start=task.trajectory.lift_start)
    assert held.success, held  # lifted and held without slipping
    verdict = task.verdict()
    assert not verdict.success
    assert "in the shake" in verdict.reason and verdict.shake_slip_m > success.max_slip_m
    # A firm grip on the same box survives it.
    firm = _top_down_grasp(_config(object_friction=1.0, object_density_kg_m3=300.0)).verdict()
    assert firm.success and 0.0 < firm.shake_slip_m < 0.02


def _soft_grasp(max_penetration_m: float) -> GraspTask:
    """The firm grasp of BOX on soft hand–object contacts (time constant 0.1 s): the fingers sink over a
    centimetre into the object and carry it that way."""
    shake = ShakeConfig(max_penetration_m=max_penetration_m)
    config = _config(object_density_kg_m3=300.0).model_copy(update={"success": SuccessConfig(shake=shake)})
    return _top_down_grasp(config, object_solref_timeconst_s=0.1)


def test_the_shake_rejects_an_object_held_only_by_penetration() -> None:
    lenient = _soft_grasp(max_penetration_m=0.05).verdict()
    assert lenient.success, lenient  # lifted, held and shaken without slipping: it is carried on the sunk fingers
    assert lenient.shake_penetration_m > 0.01
    verdict = _soft_grasp(max_penetration_m=ShakeConfig().max_penetration_m).verdict()
    assert not verdict.success
    assert "inside the object in the shake" in verdict.reason, verdict.reason
    # The same grasp on the default stiff contacts sinks in a couple of millimetres and passes.
    firm = _top_down_grasp(_config(object_density_kg_m3=300.0)).verdict()
    assert firm.success and 0.0 < firm.shake_penetration_m < ShakeConfig().max_penetration_m


def test_the_lite_hand_has_four_fingers_in_the_scene() -> None:
    sim = GraspSimulation(_config(hand="shadow_lite"))
    sim.reset(BOX, TOP_DOWN, np.random.default_rng(0))
    assert sim.scene is not None
    assert len(sim.scene.index.fingertip_bodies) == 4
    assert mujoco.mj_name2id(sim.scene.model, mujoco.mjtObj.mjOBJ_BODY, "hand/rh_lfdistal") < 0
