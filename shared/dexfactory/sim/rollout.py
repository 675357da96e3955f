"""Rollout: the grasp task driven by the grasp skill for one episode, recording what a dataset needs.

Per control step t the recorder stores the observation before acting — camera frames, proprioception,
binarized fingertip contacts, the privileged state — then the observable action â_t: the wrist
displacement from the measured wrist pose to the commanded one (position delta in metres and rotation-vector
delta in radians, both in the world frame) followed by the absolute finger actuator targets (radians).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dexfactory.geometry.mesh_object import GraspedObject
from dexfactory.geometry.transforms import quat_from_matrix
from dexfactory.sim.grasp_task import GraspObservation, GraspTask
from dexfactory.sim.observation import policy_input
from dexfactory.sim.randomization import RandomizationDraw
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.sim.success_filter import SuccessVerdict
from dexfactory.skill.grasp_skill import GraspSkill
from dexfactory.skill.params import SkillParams
from dexfactory.skill.reference_trajectory import HandPose


@dataclass
class Episode:
    """One recorded grasp attempt. Arrays are indexed by control step (length T)."""

    shape: GraspedObject
    skill: SkillParams
    seed: int
    draw: RandomizationDraw
    verdict: SuccessVerdict
    state: NDArray[np.float32]  # (T, S) observation.state: proprioception
    contacts: NDArray[np.float32]  # (T, n_fingers) binarized fingertip contacts
    action: NDArray[np.float32]  # (T, 6 + n_q) observable action
    privileged: NDArray[np.float32]  # (T, P) privileged state s_t
    residual: NDArray[np.float32]  # (T, 6 + n_q) normalised residual used (zeros for the reference)
    lift_m: NDArray[np.float64]  # (T,) object height above rest after each step
    object_in_palm_m: NDArray[np.float64]  # (T, 3) object position in the wrist frame after each step
    object_start_pose: NDArray[np.float64] = field(default_factory=lambda: np.zeros(7))  # settled: xyz, wxyz
    frames: dict[str, NDArray[np.uint8]] = field(default_factory=dict)  # camera → (T, H, W, 3); {}: not rendered

    @property
    def length(self) -> int:
        return int(self.state.shape[0])

    @property
    def success(self) -> bool:
        return self.verdict.success


def rollout(
    sim: GraspSimulation,
    shape: GraspedObject,
    skill: SkillParams,
    seed: int,
    grasp_skill: GraspSkill | None = None,
    renderer: FrameRenderer | None = None,
    *,
    render_rejected: bool = True,
) -> Episode:
    """Run one episode of the grasp task under the grasp skill (ξ_t plus its residual policy, if any).

    The seed fixes the randomization draw, so the same inputs give the same arrays. Frames are rendered
    only when ``renderer`` is given and ``sim.config.render.enabled``, and for a rejected episode only if
    ``render_rejected``. The skill reads no frames, so they are rendered after the verdict from the states
    recorded at each step: the same pixels as rendering them live, and none spent on a rejected attempt
    nobody keeps.
    """
    grasp_skill = grasp_skill or GraspSkill()
    task = GraspTask(sim, grasp_skill.bounds)
    cameras = sim.config.render.cameras if (renderer is not None and sim.config.render.enabled) else ()
    task.reset(shape, skill, seed)
    assert sim.draw is not None
    R0, p0 = sim.object_pose
    object_start_pose = np.concatenate([p0, quat_from_matrix(R0)])
    observations: list[GraspObservation] = []
    shown: list[NDArray[np.float64]] = []
    actions: list[NDArray[np.float32]] = []
    residuals: list[NDArray[np.float32]] = []

    def control(observation: GraspObservation) -> HandPose:
        with_shape = grasp_skill.observes_shape
        policy_in = policy_input(observation.privileged, shape, with_shape) if grasp_skill.policy else None
        residual = grasp_skill.residual(policy_in)
        command = task.command(residual)
        observations.append(observation)
        if cameras:
            shown.append(sim.shown_state())
        actions.append(task.observable_action(command, observation))
        n_action = grasp_skill.bounds.action_size(command.q.shape[0])
        residuals.append((np.zeros(n_action) if residual is None else residual).astype(np.float32))
        return command

    verdict = task.run(control)
    frames = {}
    if cameras and (verdict.success or render_rejected):
        assert renderer is not None
        frames = replay_frames(sim, renderer, cameras, shown)
    return Episode(
        shape=shape,
        skill=skill,
        seed=seed,
        draw=sim.draw,
        verdict=verdict,
        state=np.stack([o.proprioception for o in observations]),
        contacts=np.stack([o.contacts for o in observations]),
        action=np.stack(actions),
        privileged=np.stack([o.privileged for o in observations]),
        residual=np.stack(residuals),
        lift_m=task.lift_m,
        object_in_palm_m=task.object_in_palm_m,
        object_start_pose=object_start_pose,
        frames=frames,
    )


def replay_frames(
    sim: GraspSimulation, renderer: FrameRenderer, cameras: tuple[str, ...], states: list[NDArray[np.float64]]
) -> dict[str, NDArray[np.uint8]]:
    """Camera → (T, H, W, 3): the cameras rendered at each state of ``GraspSimulation.shown_state``."""
    assert sim.scene is not None
    frames: dict[str, list[NDArray[np.uint8]]] = {cam: [] for cam in cameras}
    for state in states:
        sim.show(state)
        for cam in cameras:
            frames[cam].append(renderer.render(sim.scene.model, sim.data, sim.scene.index.cameras[cam]))
    return {cam: np.stack(images) for cam, images in frames.items()}
