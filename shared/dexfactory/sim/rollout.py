"""Rollout: run the grasp skill for one episode and record what a dataset needs.

Per control step t the recorder stores the observation before acting — camera frames, proprioception,
binarized fingertip contacts, the privileged state — then the observable action â_t: the wrist
displacement from the measured wrist pose to the commanded one (position delta in metres and rotation-vector
delta in radians, both in the world frame) followed by the absolute finger actuator targets (radians).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.geometry.transforms import quat_from_matrix, rotvec_from_matrix
from dexfactory.sim.observation import policy_input, privileged_state, proprioception
from dexfactory.sim.randomization import RandomizationDraw
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.sim.success_filter import SuccessVerdict, success_filter
from dexfactory.skill.grasp_skill import GraspSkill
from dexfactory.skill.params import SkillParams


@dataclass
class Episode:
    """One recorded grasp attempt. Arrays are indexed by control step (length T)."""

    shape: ShapeParams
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
    frames: dict[str, NDArray[np.uint8]] = field(default_factory=dict)  # camera → (T, H, W, 3)

    @property
    def length(self) -> int:
        return int(self.state.shape[0])

    @property
    def success(self) -> bool:
        return self.verdict.success


def rollout(
    sim: GraspSimulation,
    shape: ShapeParams,
    skill: SkillParams,
    seed: int,
    grasp_skill: GraspSkill | None = None,
    renderer: FrameRenderer | None = None,
) -> Episode:
    """Run one episode. The seed fixes the randomization draw, so the same inputs give the same arrays.

    Frames are rendered only when ``renderer`` is given and ``sim.config.render.enabled``.
    """
    grasp_skill = grasp_skill or GraspSkill()
    trajectory = sim.reset(shape, skill, np.random.default_rng(seed))
    assert sim.scene is not None and sim.data is not None and sim.draw is not None
    R0, p0 = sim.object_pose
    object_start_pose = np.concatenate([p0, quat_from_matrix(R0)])
    cameras = sim.config.render.cameras if (renderer is not None and sim.config.render.enabled) else ()
    T = len(trajectory)
    frames = {c: np.zeros((T, renderer.height, renderer.width, 3), np.uint8) for c in cameras} if renderer else {}
    states, contacts, actions, privs, residuals, lifts, in_palm = [], [], [], [], [], [], []
    for t in range(T):
        reading = sim.contacts()
        priv = privileged_state(sim, reading)
        R_meas, p_meas = sim.wrist_pose
        states.append(proprioception(sim))
        contacts.append(reading.touching.astype(np.float32))
        privs.append(priv)
        for cam in cameras:
            assert renderer is not None
            frames[cam][t] = renderer.render(sim.scene.model, sim.data, sim.scene.index.cameras[cam])
        policy_in = policy_input(priv, shape, grasp_skill.observes_shape) if grasp_skill.policy else None
        command, residual = grasp_skill.command(trajectory, t, policy_in)
        actions.append(np.concatenate([
            command.p - p_meas, rotvec_from_matrix(command.R @ R_meas.T), sim.clip_finger_targets(command.q),
        ]).astype(np.float32))  # fmt: skip
        residuals.append(residual.astype(np.float32))
        sim.step(command)
        R_h, p_h = sim.wrist_pose
        lifts.append(sim.object_lift_m)
        in_palm.append(R_h.T @ (sim.object_pose[1] - p_h))
    lift_arr, palm_arr = np.asarray(lifts), np.asarray(in_palm)
    hz = sim.config.timing.control_hz
    verdict = success_filter(lift_arr, palm_arr, hz, sim.config.success)
    return Episode(
        shape=shape,
        skill=skill,
        seed=seed,
        draw=sim.draw,
        verdict=verdict,
        state=np.stack(states),
        contacts=np.stack(contacts),
        action=np.stack(actions),
        privileged=np.stack(privs),
        residual=np.stack(residuals),
        lift_m=lift_arr,
        object_in_palm_m=palm_arr,
        object_start_pose=object_start_pose,
        frames=frames,
    )
