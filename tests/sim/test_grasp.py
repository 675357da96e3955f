import numpy as np
import pytest
from dexfactory.config import RandomizationConfig, RenderConfig, SimConfig
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.sim.grasp_task import GraspObservation, GraspTask
from dexfactory.sim.hand import HAND_INFO
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.rollout import rollout
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.grasp_skill import GraspSkill, apply_residual
from dexfactory.skill.params import ResidualBounds, SkillParams
from dexfactory.skill.reference_trajectory import DEFAULT_PLAN, HandPose, finger_targets

BOX = ShapeParams(0.03, 0.03, 0.06, 0.2, 0.2)  # a 6 x 6 x 12 cm box with rounded edges
TOP_DOWN = SkillParams(elevation_deg=90.0, azimuth_deg=0.0)


def test_reference_skill_lifts_a_standard_box() -> None:
    sim = GraspSimulation(SimConfig(randomization=RandomizationConfig.off()))
    ep = rollout(sim, BOX, TOP_DOWN, seed=0)
    assert ep.success, ep.verdict
    assert ep.verdict.lift_height_m > 0.08  # the skill lifts 12 cm
    assert ep.verdict.slip_m < 0.01
    assert ep.contacts[-1].sum() >= 3  # held by several fingertips at the end


def test_released_object_is_rejected_by_the_success_filter() -> None:
    task = GraspTask(GraspSimulation(SimConfig(randomization=RandomizationConfig.off())))
    task.reset(BOX, TOP_DOWN, seed=0)

    def release_after_lift(observation: GraspObservation) -> HandPose:
        """The reference skill, but the fingers open again once the object is up."""
        pose = task.command()
        if task.trajectory.phase(task.t) == "hold":
            pose = HandPose(R=pose.R, p=pose.p, q=task.trajectory.x0.q)
        return pose

    verdict = task.run(release_after_lift)
    assert task.lift_m.max() > 0.05  # it was lifted ...
    assert not verdict.success  # ... but not held
    assert verdict.reason in {"dropped after lifting"} or verdict.reason.startswith("held only")


def test_identical_seeds_give_identical_arrays() -> None:
    config = SimConfig(render=RenderConfig(width=64, height=64))
    renderer = FrameRenderer(64, 64)
    shape = ShapeParams(0.035, 0.025, 0.07, 0.8, 1.3)
    z = SkillParams(elevation_deg=78.0, azimuth_deg=40.0)
    a = rollout(GraspSimulation(config), shape, z, seed=5, renderer=renderer)
    b = rollout(GraspSimulation(config), shape, z, seed=5, renderer=renderer)
    for name in ("state", "contacts", "action", "privileged", "lift_m"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.frames["left"], b.frames["left"])
    assert a.draw == b.draw and a.verdict == b.verdict
    c = rollout(GraspSimulation(config), shape, z, seed=6, renderer=renderer)
    assert c.draw != a.draw
    assert not np.array_equal(c.frames["left"], a.frames["left"])


def test_recorded_episode_shapes_and_actions() -> None:
    renderer = FrameRenderer(48, 48)
    sim = GraspSimulation(SimConfig(render=RenderConfig(width=48, height=48, cameras=("left", "right"))))
    ep = rollout(sim, BOX, TOP_DOWN, seed=1, renderer=renderer)
    T = ep.length
    assert T == 43  # 1.5 + 1.0 + 1.0 + 0.8 s at 10 Hz
    assert ep.frames["left"].shape == (T, 48, 48, 3) and set(ep.frames) == {"left", "right"}
    assert ep.frames["left"].std() > 5  # a picture, not a blank frame
    assert ep.action.shape == (T, 6 + 18) and ep.contacts.shape == (T, 5)
    # Finger targets in the action follow the reference: open at the start, closed at the end.
    assert ep.action[-1, 6:].sum() > ep.action[0, 6:].sum() + 5


class _Constant:
    def __init__(self, value: np.ndarray) -> None:
        self.value = value

    def residual(self, privileged_state: np.ndarray) -> np.ndarray:
        return self.value


class _Recording(_Constant):
    observes_shape = True  # as an SB3ResidualPolicy trained with shape_in_observation says

    def __init__(self, value: np.ndarray) -> None:
        super().__init__(value)
        self.inputs: list[np.ndarray] = []

    def residual(self, privileged_state: np.ndarray) -> np.ndarray:
        self.inputs.append(privileged_state)
        return self.value


def test_a_policy_that_observes_the_shape_gets_it_after_the_state() -> None:
    sim = GraspSimulation(SimConfig(randomization=RandomizationConfig.off()))
    policy = _Recording(np.zeros(24))
    ep = rollout(sim, BOX, TOP_DOWN, seed=0, grasp_skill=GraspSkill(policy))
    assert len(policy.inputs) == ep.length
    for t, seen in enumerate(policy.inputs):
        np.testing.assert_array_equal(seen[:-5], ep.privileged[t])  # the recorded s_t keeps its layout
        np.testing.assert_allclose(seen[-5:], [BOX.a1, BOX.a2, BOX.a3, BOX.eps1, BOX.eps2], rtol=1e-6)


def test_residual_is_bounded_and_checked() -> None:
    bounds = ResidualBounds()
    q = finger_targets(HAND_INFO["shadow_hand"], DEFAULT_PLAN.preshape)
    ref = HandPose(R=np.eye(3), p=np.zeros(3), q=q)
    moved = apply_residual(ref, np.full(24, 5.0), bounds)  # clipped to +1
    np.testing.assert_allclose(moved.p, [0.02, 0.02, 0.02])
    np.testing.assert_allclose(moved.q - q, 0.3)
    sim = GraspSimulation(SimConfig(randomization=RandomizationConfig.off()))
    with pytest.raises(ValueError, match="the residual has 3 values, the skill needs 24"):
        rollout(sim, BOX, TOP_DOWN, seed=0, grasp_skill=GraspSkill(_Constant(np.zeros(3))))
    ep = rollout(sim, BOX, TOP_DOWN, seed=0, grasp_skill=GraspSkill(_Constant(np.full(24, 0.5))))
    np.testing.assert_allclose(ep.residual, 0.5)
    ep = rollout(sim, BOX, TOP_DOWN, seed=0, grasp_skill=GraspSkill(_Constant(np.full(24, 7.0))))
    np.testing.assert_allclose(ep.residual, 1.0)  # recorded as applied: clipped
    assert sim.scene is not None
    ctrl = sim.scene.model.actuator_ctrlrange[sim.scene.index.finger_actuators]
    assert np.all(ep.action[:, 6:] <= ctrl[:, 1] + 1e-6) and np.all(ep.action[:, 6:] >= ctrl[:, 0] - 1e-6)


def test_frames_rendered_after_the_verdict_are_the_pixels_rendered_live() -> None:
    config = SimConfig(render=RenderConfig(width=64, height=64, cameras=("left", "closeup")))
    renderer = FrameRenderer(64, 64)
    shape = ShapeParams(0.035, 0.025, 0.07, 0.8, 1.3)
    z = SkillParams(elevation_deg=78.0, azimuth_deg=40.0)
    task = GraspTask(GraspSimulation(config), renderer=renderer)
    task.reset(shape, z, seed=5)
    live: list[GraspObservation] = []
    task.run(lambda observation: live.append(observation) or task.command())
    replayed = rollout(GraspSimulation(config), shape, z, seed=5, renderer=renderer)
    for cam in ("left", "closeup"):
        np.testing.assert_array_equal(replayed.frames[cam], np.stack([o.frames[cam] for o in live]), err_msg=cam)
    assert not np.array_equal(replayed.frames["left"][0], replayed.frames["left"][-1])  # the hand moved


def test_a_rejected_attempt_is_rendered_only_when_asked() -> None:
    config = SimConfig(render=RenderConfig(width=32, height=32), randomization=RandomizationConfig.off())
    renderer = FrameRenderer(32, 32)
    thin = ShapeParams(0.012, 0.012, 0.03, 1.0, 1.0)  # slips between the fingers
    skipped = rollout(GraspSimulation(config), thin, TOP_DOWN, seed=0, renderer=renderer, render_rejected=False)
    assert not skipped.success and skipped.frames == {}
    kept = rollout(GraspSimulation(config), thin, TOP_DOWN, seed=0, renderer=renderer)
    assert kept.frames["left"].shape == (kept.length, 32, 32, 3)
    np.testing.assert_array_equal(kept.action, skipped.action)  # the physics did not depend on rendering
