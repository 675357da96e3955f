"""Demonstrations recorded in a visual domain: the stand-in for a team's teleoperated demos of one object.

A demonstrator — the residual expert on the privileged state, as generation runs it, with Gaussian noise on
its normalised residual (a teleoperator is not the expert) — drives the closed-loop trials of an evaluation
spec: the same domain, physics and per-trial draws an evaluation of that spec meets. The successful trials
are written as a LeRobot v3.0 dataset exactly as a generation job writes one (``write_shard`` then
``finalize_job``), so import, fitting p(z) and BC read them like any other dataset.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexfactory.bc.domains import resolve_domain
from dexfactory.bc.evaluation import ResidualDriver, TrialCase, evaluate
from dexfactory.bc.evaluation_record import EvaluatedObject, EvaluationSpec
from dexfactory.config import RenderConfig, SceneConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec
from dexfactory.distributions import Constant, ObjectDistribution
from dexfactory.generation.finalize import finalize_job
from dexfactory.generation.shard import ShardEpisodes, attempt_record, episode_metadata, write_shard
from dexfactory.geometry.transforms import quat_from_matrix
from dexfactory.sim.grasp_task import GraspObservation, GraspTask
from dexfactory.sim.observation import policy_input
from dexfactory.sim.rollout import Episode
from dexfactory.sim.success_filter import SuccessVerdict
from dexfactory.skill.grasp_skill import GraspSkill
from dexfactory.skill.reference_trajectory import HandPose
from dexfactory.storage.base import ObjectStore

DEMONSTRATOR_TASK = "Grasp the object on the table and lift it (teleoperated stand-in)."


class DemonstratorDriver(ResidualDriver):
    """The expert with action noise, recording each trial as an ``Episode`` (frames as the domain shows
    them, noise included).

    :param action_noise: standard deviation of the Gaussian noise added to the normalised residual
        (residual units: 1 is the bound), drawn per step from the trial's noise seed.
    """

    renders_each_step = True

    def __init__(self, skill: GraspSkill, action_noise: float, camera: str, image_size: int) -> None:
        super().__init__(skill)
        self.action_noise, self.camera, self.image_size = action_noise, camera, image_size
        self.episodes: list[Episode] = []

    def reset(self, task: GraspTask, obj: EvaluatedObject, case: TrialCase) -> None:
        super().reset(task, obj, case)
        self.case = case
        self.rng = np.random.default_rng([case.noise_seed, 1])  # not the image-noise stream itself
        R0, p0 = task.sim.object_pose
        self.object_start_pose = np.concatenate([p0, quat_from_matrix(R0)])
        self.observations: list[GraspObservation] = []
        self.actions: list[NDArray[np.float32]] = []
        self.residuals: list[NDArray[np.float32]] = []

    def __call__(self, observation: GraspObservation) -> HandPose:
        assert self.task.sim.shape is not None
        privileged = policy_input(observation.privileged, self.task.sim.shape, self.skill.observes_shape)
        n = self.bounds.action_size(self.task.trajectory(self.task.t).q.shape[0])
        expert = self.skill.residual(privileged)
        residual = np.zeros(n) if expert is None else np.asarray(expert, dtype=np.float64)
        noisy = np.clip(residual + self.rng.normal(0.0, self.action_noise, n), -1.0, 1.0)
        command = self.task.command(noisy)
        self.observations.append(observation)
        self.actions.append(self.task.observable_action(command, observation))
        self.residuals.append(noisy.astype(np.float32))
        return command

    def finish(self, verdict: SuccessVerdict) -> None:
        sim, obs = self.task.sim, self.observations
        assert sim.draw is not None
        self.episodes.append(
            Episode(
                shape=self.obj.grasped(None), skill=self.case.skill, seed=self.case.episode_seed, draw=sim.draw,
                verdict=verdict, state=np.stack([o.proprioception for o in obs]),
                contacts=np.stack([o.contacts for o in obs]), action=np.stack(self.actions),
                privileged=np.stack([o.privileged for o in obs]), residual=np.stack(self.residuals),
                lift_m=self.task.lift_m, object_in_palm_m=self.task.object_in_palm_m,
                object_start_pose=self.object_start_pose,
                frames={self.camera: np.stack([o.frames[self.camera] for o in obs])},
            )
        )  # fmt: skip


@dataclass(frozen=True)
class Demonstrations:
    """What a recording produced: the dataset's manifest, and how many trials it took."""

    manifest: dict[str, Any]
    attempted: int
    accepted: int


def record_demonstrations(
    spec: EvaluationSpec,
    skill: GraspSkill,
    store: ObjectStore,
    dataset_id: str,
    *,
    count: int,
    action_noise: float = 0.1,
    image_size: int = 96,
    camera: str = "left",
    policy_id: str = "default",
) -> Demonstrations:
    """Run the spec's trials of its one object with the noisy expert and write the first ``count``
    successful ones to ``store`` as the dataset ``datasets/<dataset_id>/``, as an embedded job writes one
    (register it as a tenant's with ``dexfactory.datasets.importer``).

    Raises ``ValueError`` for a spec with more than one object, or when fewer than ``count`` trials succeed
    (give it more ``trials_per_object``).
    """
    if len(spec.objects) != 1:
        raise ValueError(f"demonstrations are of one object; the spec lists {len(spec.objects)}")
    driver = DemonstratorDriver(skill, action_noise, camera, image_size)
    evaluate(spec, None, "local", driver=driver)
    kept = [ep for ep in driver.episodes if ep.success][:count]
    if len(kept) < count:
        raise ValueError(
            f"{len(kept)} of {len(driver.episodes)} demonstration trials succeeded, {count} wanted: "
            "raise trials_per_object or lower the action noise"
        )
    obj = spec.objects[0]
    if obj.shape is None:
        raise ValueError("the recorded demonstrations are of a superquadric: give the object's shape")
    shape = obj.shape.params()
    generation = GenerationSpec(
        skill_distribution=spec.skill_distribution,
        object_distribution=ObjectDistribution(**{k: Constant(value=v) for k, v in shape.to_dict().items()}),
        num_trajectories=count, shard_size=count, policy=policy_id, seed=spec.seed,
        scene=SceneConfig(
            hand=spec.hand, object_density_kg_m3=Constant(value=obj.density_kg_m3), object_friction=obj.friction
        ),
        render=RenderConfig(width=image_size, height=image_size, cameras=(camera,)),
        randomization=resolve_domain(spec.domain).randomization,
        dataset=DatasetTarget(id=dataset_id), task=DEMONSTRATOR_TASK,
    )  # fmt: skip
    job_id = f"demos-{dataset_id}"
    meta = [episode_metadata(ep, slot, 0, True, policy_id) for slot, ep in enumerate(kept)]
    attempts = [attempt_record(ep, k, 0) for k, ep in enumerate(driver.episodes)]
    write_shard(generation, job_id, ShardEpisodes(0, count, kept, meta, attempts), store)
    manifest = finalize_job(generation, job_id, store)
    return Demonstrations(manifest, attempted=len(driver.episodes), accepted=sum(e.success for e in driver.episodes))
