"""The grasp task: one episode of grasping object φ with skill z, as named hooks (after dm_control's Task).

Generation (``rollout``), residual RL (``GraspResidualEnv``) and closed-loop evaluation all drive this one
task, so they share the step order, the measurements and the success filter's verdict:

- ``reset``: build the scene for shape φ, skill z and seed, plan the reference trajectory ξ.
- ``observe``: the privileged state s_t and the observable part (proprioception, contacts, frames).
- ``command``: the hand pose for this control step: ξ_t displaced by a normalised residual Δ, if any.
- ``step``: hold a commanded pose for one control period, then ``measure``.
- ``measure``: what the success filter and the reward read (lift, object in the palm, contacts).
- ``verdict``: the success filter's verdict on the measurements so far, with its reason; once the episode
  is done and the hold passed, after the shake (``shake``: run once, not recorded).

A caller with its own controller needs no loop of its own: ``run`` observes, asks the controller for the
command, steps, and judges. A vision (BC) policy outputs the observable action â_t (6-D wrist displacement
plus absolute finger targets); ``observable_command`` turns it into the pose to step::

    task.reset(shape, z, seed)
    verdict = task.run(lambda obs: task.observable_command(bc_policy(obs), obs))
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dexfactory.geometry.mesh_object import GraspedObject
from dexfactory.geometry.transforms import matrix_from_rotvec, rotvec_from_matrix
from dexfactory.sim.observation import privileged_state, proprioception
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.simulation import ContactReading, GraspSimulation
from dexfactory.sim.success_filter import ShakeMeasurement, SuccessVerdict, judge_shake, success_filter
from dexfactory.skill.grasp_skill import apply_residual
from dexfactory.skill.params import ResidualBounds, SkillParams
from dexfactory.skill.reference_trajectory import HandPose, ReferenceTrajectory

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class GraspObservation:
    """What can be observed at one control step, before acting.

    :param privileged: s_t, the residual policy's state (``observation.privileged_state``).
    :param proprioception: the robot-observable ``observation.state`` (``observation.proprioception``).
    :param contacts: binarized fingertip contacts, (n_fingers,).
    :param wrist_rotation: measured wrist rotation, world frame, 3×3.
    :param wrist_position_m: measured wrist position, world frame, metres.
    :param frames: camera name → (H, W, 3) uint8 image; empty when the task renders nothing.
    """

    privileged: NDArray[np.float32]
    proprioception: NDArray[np.float32]
    contacts: NDArray[np.float32]
    wrist_rotation: FloatArray
    wrist_position_m: FloatArray
    frames: dict[str, NDArray[np.uint8]] = field(default_factory=dict)


@dataclass(frozen=True)
class GraspMeasurement:
    """What the success filter and the reward read after a control step (world frame, metres, newtons).

    :param lift_m: object height above its resting height.
    :param object_in_palm_m: object position in the wrist frame (its drift over the hold is the slip).
    :param fingertips_m: fingertip positions, (n_fingers, 3).
    :param contact_points_m: the predicted fingertip contact points on the object, (n_fingers, 3).
    :param contact_force_n: force each fingertip applies to the object, (n_fingers, 3).
    """

    lift_m: float
    object_in_palm_m: FloatArray
    fingertips_m: FloatArray
    contact_points_m: FloatArray
    contact_force_n: FloatArray


#: A controller maps the observation at a control step to the hand pose to command.
Controller = Callable[[GraspObservation], HandPose]


class GraspTask:
    """One grasp episode at a time over a ``GraspSimulation``.

    :param sim: the physics (its config gives the control rate and the success filter's thresholds).
    :param bounds: scale of the normalised residual Δ that ``command`` applies.
    :param renderer: renders ``sim.config.render.cameras`` into each observation when rendering is enabled.
    """

    def __init__(
        self,
        sim: GraspSimulation,
        bounds: ResidualBounds | None = None,
        renderer: FrameRenderer | None = None,
    ) -> None:
        self.sim = sim
        self.bounds = bounds or ResidualBounds()
        self.renderer = renderer
        self.cameras = sim.config.render.cameras if (renderer is not None and sim.config.render.enabled) else ()
        self._lift: list[float] = []
        self._in_palm: list[FloatArray] = []
        self._reading: ContactReading | None = None
        self._last_command: HandPose | None = None
        self._shake: ShakeMeasurement | None = None

    # ------------------------------------------------------------------ hooks
    def reset(self, shape: GraspedObject, skill: SkillParams, seed: int) -> ReferenceTrajectory:
        """Build the scene for φ and z, randomized by the seed, and plan ξ; the hand waits at x0."""
        trajectory = self.sim.reset(shape, skill, np.random.default_rng(seed))
        self._lift, self._in_palm = [], []
        self._reading = None
        self._last_command, self._shake = None, None
        return trajectory

    def observe(self) -> GraspObservation:
        """The observation at the current control step (before acting)."""
        sim = self.sim
        reading = self._contacts()
        privileged = privileged_state(sim, reading)
        R, p = sim.wrist_pose
        state = proprioception(sim)
        frames: dict[str, NDArray[np.uint8]] = {}
        if self.cameras:
            assert self.renderer is not None and sim.scene is not None
            for cam in self.cameras:
                frames[cam] = self.renderer.render(sim.scene.model, sim.data, sim.scene.index.cameras[cam])
        return GraspObservation(
            privileged=privileged,
            proprioception=state,
            contacts=reading.touching.astype(np.float32),
            wrist_rotation=R,
            wrist_position_m=p,
            frames=frames,
        )

    def command(self, residual: FloatArray | None = None) -> HandPose:
        """ξ_t ⊕ Δ: the reference pose of this control step displaced by a normalised residual in [−1, 1]^k
        (clipped; k = 6 + finger actuators); None commands ξ_t itself."""
        reference = self.trajectory(self.sim.t)
        if residual is None:
            return reference
        n = self.bounds.action_size(reference.q.shape[0])
        if residual.shape != (n,):
            raise ValueError(f"the residual has {residual.shape[0]} values, the skill needs {n}")
        return apply_residual(reference, residual, self.bounds)

    def step(self, command: HandPose) -> GraspMeasurement:
        """Hold the commanded pose for one control period; the measurement after it joins the episode's."""
        self.sim.step(command)
        self._reading = None
        self._last_command = command
        measurement = self.measure()
        self._lift.append(measurement.lift_m)
        self._in_palm.append(measurement.object_in_palm_m)
        return measurement

    def measure(self) -> GraspMeasurement:
        """The measurement of the current state."""
        sim = self.sim
        R_h, p_h = sim.wrist_pose
        return GraspMeasurement(
            lift_m=sim.object_lift_m,
            object_in_palm_m=R_h.T @ (sim.object_pose[1] - p_h),
            fingertips_m=sim.fingertip_positions(),
            contact_points_m=sim.contact_points_world(),
            contact_force_n=self._contacts().force,
        )

    def verdict(self, end: int | None = None) -> SuccessVerdict:
        """The success filter's verdict on the steps so far (or the first ``end``): lifted and held without
        slipping from the start of the lift; once the episode is done, also through the shake."""
        config = self.sim.config.success
        verdict = success_filter(
            self.lift_m[:end],
            self.object_in_palm_m[:end],
            self.sim.config.timing.control_hz,
            config,
            lift_start=self.trajectory.lift_start,
        )
        if not verdict.success or not config.shake.enabled or not self.done:
            return verdict
        return judge_shake(verdict, self.shake(), config)

    def shake(self) -> ShakeMeasurement:
        """Shake the hand after the episode (once; later calls return the same measurement): the last
        commanded pose, its wrist circling in the vertical x–z plane (``SuccessConfig.shake``)."""
        if self._shake is None:
            shake = self.sim.config.success.shake
            hz = self.sim.config.timing.control_hz
            last = self._last_command or self.trajectory(self.t)
            before = self.measure().object_in_palm_m
            omega = 2.0 * np.pi * shake.frequency_hz
            lift, in_palm, penetration = [], [], []
            t = self.sim.t  # the shake is after the episode, not steps of it
            for k in range(1, max(1, round(shake.duration_s * hz)) + 1):
                phase = omega * k / hz
                offset = shake.amplitude_m * np.array([np.sin(phase), 0.0, 1.0 - np.cos(phase)])
                self.sim.step(HandPose(R=last.R, p=last.p + offset, q=last.q))
                self._reading = None
                m = self.measure()
                lift.append(m.lift_m)
                in_palm.append(m.object_in_palm_m)
                penetration.append(self._contacts().penetration_m)
            self.sim.t = t
            self._shake = ShakeMeasurement(np.asarray(lift), np.asarray(in_palm), before, np.asarray(penetration))
        return self._shake

    # ------------------------------------------------------------------ driving and the observable action
    def run(self, controller: Controller) -> SuccessVerdict:
        """Drive the rest of the episode: each control step observe, command what the controller returns,
        step; then the verdict."""
        while not self.done:
            self.step(controller(self.observe()))
        return self.verdict()

    def observable_action(self, command: HandPose, observation: GraspObservation) -> NDArray[np.float32]:
        """â_t for a commanded pose: the wrist displacement from the observed wrist pose (position delta in
        metres, rotation-vector delta in radians, both world frame) and the finger targets the hand is sent
        (radians, clipped to the actuators' ranges)."""
        R, p = observation.wrist_rotation, observation.wrist_position_m
        return np.concatenate(
            [command.p - p, rotvec_from_matrix(command.R @ R.T), self.sim.clip_finger_targets(command.q)]
        ).astype(np.float32)

    def observable_command(self, action: NDArray[np.floating], observation: GraspObservation) -> HandPose:
        """The pose an observable action â_t asks for: the inverse of ``observable_action``."""
        a = np.asarray(action, dtype=np.float64)
        R, p = observation.wrist_rotation, observation.wrist_position_m
        return HandPose(R=matrix_from_rotvec(a[3:6]) @ R, p=p + a[:3], q=a[6:])

    # ------------------------------------------------------------------ state
    @property
    def trajectory(self) -> ReferenceTrajectory:
        """ξ of the current episode."""
        assert self.sim.trajectory is not None, "reset the task first"
        return self.sim.trajectory

    @property
    def t(self) -> int:
        """The current control step."""
        return self.sim.t

    @property
    def done(self) -> bool:
        """Whether the episode has run the reference trajectory's length."""
        return self.sim.done

    @property
    def lift_m(self) -> FloatArray:
        """(T,) object height above its resting height after each step so far, metres."""
        return np.asarray(self._lift)

    @property
    def object_in_palm_m(self) -> FloatArray:
        """(T, 3) object position in the wrist frame after each step so far, metres."""
        return np.asarray(self._in_palm).reshape(-1, 3)

    def _contacts(self) -> ContactReading:
        """The fingertip contacts of the current state, read once per control step."""
        if self._reading is None:
            self._reading = self.sim.contacts()
        return self._reading
