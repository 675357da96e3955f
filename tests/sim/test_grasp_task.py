"""The grasp task's hooks: a reference episode judged by the success filter, commands, the observable action."""

import dataclasses

import numpy as np
import pytest
from dexfactory.config import RandomizationConfig, RenderConfig, SimConfig
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.sim.grasp_task import GraspObservation, GraspTask
from dexfactory.sim.rollout import rollout
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.sim.success_filter import judge_shake, success_filter
from dexfactory.skill.grasp_skill import apply_residual
from dexfactory.skill.params import ResidualBounds, SkillParams
from dexfactory.skill.reference_trajectory import DEFAULT_PLAN, HandPose

BOX = ShapeParams(0.03, 0.03, 0.06, 0.2, 0.2)
TOP_DOWN = SkillParams(elevation_deg=90.0, azimuth_deg=0.0)
# A thin, pointed shape the reference skill does not lift (found on fresh draws from p(φ) and p(z)).
HARD = ShapeParams(0.0213, 0.0245, 0.0762, 1.769, 1.094)
HARD_SKILL = SkillParams(elevation_deg=82.77, azimuth_deg=-132.05)
HARD_SEED = 395717268

# A narrow, round object, 4.2 cm across, lying on the table (found on fresh draws from p(φ) and p(z)).
NARROW = ShapeParams(0.024, 0.0211, 0.0792, 0.8606, 1.4158)
NARROW_SKILL = SkillParams(elevation_deg=74.72, azimuth_deg=114.35)

NO_RENDER = SimConfig(randomization=RandomizationConfig.off(), render=RenderConfig(enabled=False))


@pytest.mark.parametrize(
    ("shape", "skill", "seed", "lifted"), [(BOX, TOP_DOWN, 0, True), (HARD, HARD_SKILL, HARD_SEED, False)]
)
def test_hooks_run_a_reference_episode_the_success_filter_judges(
    shape: ShapeParams, skill: SkillParams, seed: int, lifted: bool
) -> None:
    task = GraspTask(GraspSimulation(NO_RENDER))
    trajectory = task.reset(shape, skill, seed)
    n_fingers = len(task.observe().contacts)
    while not task.done:
        observation = task.observe()
        assert observation.frames == {}  # no renderer, no frames
        measurement = task.step(task.command())
        assert measurement.fingertips_m.shape == measurement.contact_force_n.shape == (n_fingers, 3)
    verdict = task.verdict()
    assert task.t == len(trajectory) == len(task.lift_m) == len(task.object_in_palm_m)
    assert verdict.success is lifted, verdict
    config = task.sim.config
    hold = success_filter(
        task.lift_m, task.object_in_palm_m, config.timing.control_hz, config.success, lift_start=trajectory.lift_start
    )
    assert verdict == (judge_shake(hold, task.shake(), config.success) if hold.success else hold)
    assert task.t == len(trajectory)  # the shake is not a step of the episode
    # The rollout recorder drives the same task: same measurements, same verdict.
    episode = rollout(GraspSimulation(NO_RENDER), shape, skill, seed)
    assert episode.verdict == verdict
    np.testing.assert_array_equal(episode.lift_m, task.lift_m)
    np.testing.assert_array_equal(episode.object_in_palm_m, task.object_in_palm_m)


def test_the_thumb_tip_hooked_under_a_narrow_object_holds_it_without_slipping() -> None:
    held = rollout(GraspSimulation(NO_RENDER), NARROW, NARROW_SKILL, 0).verdict
    assert held.success and held.slip_m < NO_RENDER.success.max_slip_m, held
    # With the thumb's tip barely bent (0.6 of 1.57 rad) the object slides down in the palm.
    barely_bent = dict(DEFAULT_PLAN.closed) | {"rh_A_THJ2": 0.4, "rh_A_THJ1": 0.6}
    plan = dataclasses.replace(DEFAULT_PLAN, closed=tuple(barely_bent.items()))
    slipped = rollout(GraspSimulation(NO_RENDER, plan=plan), NARROW, NARROW_SKILL, 0).verdict
    assert not slipped.success and "slipped" in slipped.reason, slipped


def test_command_is_the_reference_displaced_by_the_residual() -> None:
    bounds = ResidualBounds(wrist_position_m=0.01)
    task = GraspTask(GraspSimulation(NO_RENDER), bounds)
    trajectory = task.reset(BOX, TOP_DOWN, 0)
    assert task.command() is trajectory(0)
    residual = np.linspace(-1.0, 1.0, 6 + len(trajectory(0).q))
    moved = task.command(residual)
    expected = apply_residual(trajectory(0), residual, bounds)
    np.testing.assert_array_equal(moved.p, expected.p)
    np.testing.assert_array_equal(moved.R, expected.R)
    assert not np.allclose(moved.p, trajectory(0).p)
    task.step(moved)
    assert task.command() is trajectory(1)  # the next control step's reference


def test_a_controller_of_observable_actions_replays_a_recorded_episode() -> None:
    """What a vision (BC) policy would do: command â_t (wrist displacement + finger targets) each step."""
    recorded = rollout(GraspSimulation(NO_RENDER), BOX, TOP_DOWN, seed=0)
    assert recorded.success
    task = GraspTask(GraspSimulation(NO_RENDER))
    task.reset(BOX, TOP_DOWN, 0)

    def replay(observation: GraspObservation) -> HandPose:
        action = recorded.action[task.t]
        pose = task.observable_command(action, observation)
        # The observable action of that pose is the action itself (float32 round trip).
        np.testing.assert_allclose(task.observable_action(pose, observation), action, atol=1e-6)
        return pose

    verdict = task.run(replay)
    assert verdict.success, verdict
    assert task.t == recorded.length
    np.testing.assert_allclose(task.lift_m, recorded.lift_m, atol=2e-3)
