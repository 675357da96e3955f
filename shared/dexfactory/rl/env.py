"""A Gymnasium environment over the grasp task: the agent outputs the residual Δ on top of ξ_t.

Each reset samples z ~ p(z) and φ ~ p(φ), or replays a recently failed pair (``TrainingSpec.replay``), builds
the scene (compiled models are cached: a reset is milliseconds) and plans the reference trajectory. The
observation is the privileged state; the action is the normalised residual in [−1, 1]^k, scaled by the bounds
into wrist position (m), wrist rotation (rad) and finger target (rad) displacements. An episode is the
reference skill's length (43 steps at 10 Hz); its last step's verdict includes the shake. The reward is
``dexfactory.rl.reward`` of the task's measurement and the residual's change after each step, weighted by
``TrainingSpec.reward``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from dexfactory.geometry.mesh_object import GraspedObject
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.objects.library import ObjectLibrary, draw_objects
from dexfactory.rl.reward import reward_terms
from dexfactory.rl.spec import TrainingSpec
from dexfactory.sim.grasp_task import GraspTask
from dexfactory.sim.observation import policy_input
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.params import SkillParams


class GraspResidualEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Residual RL over the reference grasp skill (privileged observations, no images)."""

    metadata = {"render_modes": []}  # noqa: RUF012 - gymnasium's class attribute

    def __init__(self, spec: TrainingSpec | None = None, library: ObjectLibrary | None = None) -> None:
        """:param library: where the spec's library objects are found (a preloaded one: ``ObjectLibrary.preloaded``)."""
        self.training = spec or TrainingSpec()
        self.library = library
        self.task = GraspTask(GraspSimulation(self.training.sim_config), self.training.bounds)
        # One reset to learn the sizes of this hand variant's observation and action.
        self.task.reset(ShapeParams(0.03, 0.03, 0.06, 1.0, 1.0), SkillParams(), 0)
        obs = self._observe()
        n_action = self.training.bounds.action_size(self.task.trajectory.xg.q.shape[0])
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=obs.shape, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(n_action,), dtype=np.float32)
        self._hard: list[tuple[GraspedObject, SkillParams]] = []  # failed cases to replay, oldest first
        self._case: tuple[GraspedObject, SkillParams] | None = None
        self._replayed = False
        self._previous_action = np.zeros(n_action)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Options may fix the episode: ``shape`` (ShapeParams), ``skill`` (SkillParams), ``episode_seed``."""
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        replay = self.training.replay
        self._replayed = bool("shape" not in options and self._hard and rng.random() < replay.prob)
        if self._replayed:
            shape, skill = self._hard[int(rng.integers(len(self._hard)))]
        else:
            shape = options.get("shape") or draw_objects(self.training.object_distribution, rng, 1, self.library)[0]
            skill = options.get("skill") or self.training.skill_distribution.sample(rng, 1)[0]
        episode_seed = int(options.get("episode_seed", rng.integers(0, 2**31 - 1)))
        self.task.reset(shape, skill, episode_seed)
        self._case = (shape, skill)
        self._previous_action = np.zeros(self.action_space.shape or ())
        info = {"shape": shape, "skill": skill, "episode_seed": episode_seed, "replayed": self._replayed}
        return self._observe(), info

    def step(self, action: NDArray[np.float32]) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        task = self.task
        residual = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        measurement = task.step(task.command(residual))
        terminated = task.done
        verdict = task.verdict() if terminated else None
        success = None if verdict is None else verdict.success
        terms = reward_terms(measurement, success, self.training.reward, residual, self._previous_action)
        self._previous_action = residual
        info: dict[str, Any] = {"reward_terms": terms, "lift_m": measurement.lift_m}
        if verdict is not None:
            info["is_success"] = verdict.success
            info["replayed"] = self._replayed
            self._remember(verdict.success)
            info["verdict"] = verdict
        return self._observe(), float(sum(terms.values())), terminated, False, info

    def _observe(self) -> NDArray[np.float32]:
        sim = self.task.sim
        assert sim.shape is not None
        return policy_input(self.task.observe().privileged, sim.shape, self.training.shape_in_observation)

    @property
    def hard_cases(self) -> int:
        """How many failed cases wait to be replayed."""
        return len(self._hard)

    def _remember(self, success: bool) -> None:
        case = self._case
        if case is None or self.training.replay.prob == 0.0:
            return
        if self._replayed and success:
            self._hard.remove(case)
        elif not self._replayed and not success:
            self._hard.append(case)
            del self._hard[: -self.training.replay.buffer_size]
