"""Residual PPO training → checkpoints and a policy record in the object store.

PPO (Schulman et al. 2017, stable-baselines3) on ``GraspResidualEnv`` vectorised over the cores
(SubprocVecEnv). Every ``eval_every_timesteps`` the policy is evaluated on a fixed held-out set beside the
reference skill on the same episodes; each evaluation writes a checkpoint and updates the record
(``policies/<id>/policy.json``: status, learning curve, evaluations, checkpoint key + SHA-256, config,
code version). The record is read-modify-written, so fields owned by the API (tenant) survive.
"""

from __future__ import annotations

import hashlib
import io
import tempfile
import time
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from dexfactory.code_version import code_version
from dexfactory.distributions import LibraryObjects
from dexfactory.objects.library import ObjectLibrary
from dexfactory.rl.checkpoints import SB3ResidualPolicy, checkpoint_key, stored_checkpoint_bytes
from dexfactory.rl.env import GraspResidualEnv
from dexfactory.rl.evaluation import eval_cases, evaluate, validate
from dexfactory.rl.plots import learning_curve_png
from dexfactory.rl.policy_record import PolicyRecord, update_policy_record
from dexfactory.rl.spec import PPOParams, TrainingSpec
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.version import REFERENCE_SKILL_VERSION
from dexfactory.storage.base import ObjectStore

ProgressFn = Callable[[int, int, dict[str, Any]], None]  # (timesteps done, total, latest evaluation)
#: How often the record's ``timesteps_done`` follows training between evaluations, seconds.
RECORD_EVERY_S = 10.0


class TrainingInterrupted(RuntimeError):  # noqa: N818 - a stop asked for, not an error
    """Training stopped early because ``should_stop`` said so (its worker is stopping); the record is
    ``queued`` again, for another try from the start."""


class EpisodeTerms(BaseCallback):
    """Sums each reward term over every env's episodes and logs their running means (``episode/<term>``);
    ``terms`` holds each finished episode's sums, success and replay flags."""

    def __init__(self) -> None:
        super().__init__()
        self.terms: dict[str, list[float]] = {}
        self._running: list[dict[str, float]] = []

    def _on_training_start(self) -> None:
        self._running = [{} for _ in range(self.training_env.num_envs)]  # reward term -> sum over the episode

    def _on_step(self) -> bool:
        for k, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"], strict=True)):
            for name, value in info.get("reward_terms", {}).items():
                self._running[k][name] = self._running[k].get(name, 0.0) + value
            if done:
                for name, value in self._running[k].items():
                    self.terms.setdefault(name, []).append(value)
                    self._running[k][name] = 0.0
                if "is_success" in info:
                    self.terms.setdefault("success", []).append(float(info["is_success"]))
                    self.terms.setdefault("replayed", []).append(float(info["replayed"]))
        for name, values in self.terms.items():
            if values:
                self.logger.record(f"episode/{name}", float(np.mean(values[-50:])))
        return True


class EvaluateEvery(BaseCallback):
    """Every ``eval_every_timesteps``: the trainer evaluates, checkpoints and records (``evaluate_and_save``)."""

    def __init__(self, trainer: ResidualTrainer, terms: EpisodeTerms) -> None:
        super().__init__()
        self.trainer, self.episodes, self.last_eval = trainer, terms, 0

    def _on_step(self) -> bool:
        if self.trainer.interrupted:  # a stopping worker hands back now, not after one more evaluation
            return False
        if self.num_timesteps - self.last_eval >= self.trainer.spec.eval_every_timesteps:
            self.last_eval = self.num_timesteps
            self.trainer.evaluate_and_save(self.model, self.num_timesteps, self.episodes.terms)
        return True


class ReportProgress(BaseCallback):
    """Timesteps done, to the caller and the record (``ResidualTrainer.report``)."""

    def __init__(self, trainer: ResidualTrainer) -> None:
        super().__init__()
        self.trainer = trainer

    def _on_step(self) -> bool:
        self.trainer.report(self.num_timesteps)
        return True


class StopWhen(BaseCallback):
    """Stops PPO (False) at ``total_timesteps`` (it would finish its rollout past it), past the wall-time
    budget, or when the worker is stopping (then the trainer is marked ``interrupted``)."""

    def __init__(self, trainer: ResidualTrainer) -> None:
        super().__init__()
        self.trainer = trainer

    def _on_step(self) -> bool:
        trainer = self.trainer
        if trainer.should_stop is not None and trainer.should_stop():
            trainer.interrupted = True
            return False
        if self.num_timesteps >= trainer.spec.total_timesteps:
            return False
        budget = trainer.spec.max_wall_s
        return budget is None or time.perf_counter() - trainer.started < budget


class ResidualTrainer:
    """One training job: builds the envs and PPO, trains, evaluates, checkpoints, records."""

    def __init__(
        self,
        spec: TrainingSpec,
        policy_id: str,
        store: ObjectStore,
        progress: ProgressFn | None = None,
        log_dir: Path | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> None:
        self.spec, self.policy_id, self.store, self.progress = spec, policy_id, store, progress
        self.log_dir = log_dir
        self.should_stop = should_stop
        self.interrupted = False
        library = spec.object_distribution if isinstance(spec.object_distribution, LibraryObjects) else None
        self.library = ObjectLibrary(store).preloaded(library) if library is not None else None
        self.cases = eval_cases(spec, library=self.library)
        self.eval_sim = GraspSimulation(spec.sim_config)
        self.curve: list[dict[str, Any]] = []
        self.evaluations: list[dict[str, Any]] = []
        self.best: dict[str, Any] | None = None
        self.reference: dict[str, Any] | None = None
        self.started = time.perf_counter()
        self._last_report = self._last_recorded = 0.0

    def report(self, timesteps: int, force: bool = False) -> None:
        """Progress to the caller (at most every 0.5 s) and to the record (every ``RECORD_EVERY_S``)."""
        now = time.perf_counter()
        if self.progress is not None and (force or now - self._last_report > 0.5):
            self._last_report = now
            self.progress(timesteps, self.spec.total_timesteps, self.curve[-1] if self.curve else {})
        if now - self._last_recorded > RECORD_EVERY_S:
            self._last_recorded = now
            self._record(timesteps_done=timesteps)

    def evaluate_and_save(self, model: BaseAlgorithm, timesteps: int, terms: dict[str, list[float]]) -> dict[str, Any]:
        if self.reference is None:
            self.reference = evaluate(None, self.cases, self.spec, self.eval_sim)
        residual = evaluate(SB3ResidualPolicy(model, self.policy_id, self.spec), self.cases, self.spec, self.eval_sim)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "model.zip"
            model.save(path)
            data = path.read_bytes()
        key = checkpoint_key(self.policy_id, timesteps)
        self.store.put_bytes(key, data, "application/zip")
        checkpoint = {"key": key, "sha256": hashlib.sha256(data).hexdigest(), "timesteps": timesteps, "size": len(data)}
        point = {
            "timesteps": timesteps, "wall_s": time.perf_counter() - self.started,
            "residual_success": residual["success_rate"], "reference_success": self.reference["success_rate"],
            **{f"mean_{k}": float(np.mean(v[-50:])) for k, v in terms.items() if v},
        }  # fmt: skip
        self.curve.append(point)
        self.evaluations.append(
            {"timesteps": timesteps, "checkpoint": checkpoint, "residual": residual, "reference": self.reference}
        )
        if self.best is None or point["residual_success"] >= self.best["residual_success"]:
            self.best = {**point, "checkpoint": checkpoint}
        with tempfile.TemporaryDirectory() as tmp:
            png = learning_curve_png(self.curve, Path(tmp) / "curve.png", title=self.policy_id)
            self.store.put_bytes(f"policies/{self.policy_id}/learning_curve.png", png.read_bytes(), "image/png")
        self._record(
            timesteps_done=timesteps,
            learning_curve=self.curve,
            evaluations=[_summary(e) for e in self.evaluations],
            best=self.best,
        )
        return point

    def _record(self, **fields: Any) -> PolicyRecord:
        return update_policy_record(self.store, self.policy_id, **fields)

    def train(self) -> PolicyRecord:
        """Train, evaluate, checkpoint and validate; the record ends ``succeeded`` or ``failed`` with the error
        (``queued`` again when ``should_stop`` interrupted it)."""
        import torch

        torch.set_num_threads(1)  # the envs own the cores; a small MLP update gains nothing from more threads
        self._record(  # a try after a hand-back starts from nothing: no curve or checkpoint of the last one
            policy_id=self.policy_id, status="running", spec=self.spec.model_dump(mode="json"),
            code_version=code_version(), reference_skill_version=REFERENCE_SKILL_VERSION,
            started_at=datetime.now(UTC), error=None, timesteps_done=0, learning_curve=[], evaluations=[],
            best=None, checkpoint=None, validation=None,
        )  # fmt: skip
        try:
            model, terms = self._learn()
            if self.interrupted:
                self._record(status="queued", error=None)
                raise TrainingInterrupted(f"training of {self.policy_id} stopped at {model.num_timesteps} timesteps")
            if not self.curve or self.curve[-1]["timesteps"] != model.num_timesteps:
                self.evaluate_and_save(model, model.num_timesteps, terms)
            self.report(model.num_timesteps, force=True)
            assert self.best is not None
            self._upload_logs()
            validation = self.validate_best()
        except TrainingInterrupted:
            raise
        except BaseException as exc:
            self._record(status="failed", error=f"{type(exc).__name__}: {exc}")
            raise
        return self._record(
            status="succeeded",
            checkpoint=self.best["checkpoint"],
            validation=validation,
            train_wall_s=time.perf_counter() - self.started,
            finished_at=datetime.now(UTC),
        )

    def _learn(self) -> tuple[BaseAlgorithm, dict[str, list[float]]]:
        """PPO on the vectorised envs until the total, the wall-time budget or ``should_stop``; the model and
        the reward terms of its episodes."""
        spec, p = self.spec, self.spec.ppo
        vec_cls = SubprocVecEnv if spec.n_envs > 1 else DummyVecEnv
        # fork: training also runs inside RQ work horses and CLI scripts without a __main__ guard; the envs
        # render nothing, so no OpenGL context crosses the fork.
        vec_kwargs = {"start_method": "fork"} if spec.n_envs > 1 else None
        env = make_vec_env(
            GraspResidualEnv,
            n_envs=spec.n_envs,
            seed=spec.seed,
            vec_env_cls=vec_cls,
            env_kwargs={"spec": spec, "library": self.library},
            vec_env_kwargs=vec_kwargs,
        )
        try:
            model = PPO(
                "MlpPolicy",
                env,
                learning_rate=_learning_rate(p),
                n_steps=p.n_steps,
                batch_size=p.batch_size,
                n_epochs=p.n_epochs,
                gamma=p.gamma,
                gae_lambda=p.gae_lambda,
                clip_range=p.clip_range,
                ent_coef=p.ent_coef,
                seed=spec.seed,
                device="cpu",
                verbose=0,
                tensorboard_log=str(self.log_dir) if self.log_dir else None,
                policy_kwargs={"net_arch": list(p.net_arch), "log_std_init": p.log_std_init},
            )
            # SB3 runs every callback of the list at each step: the episode's terms are in before an evaluation,
            # and a stop asked for is seen before it (the step that reaches the total is still evaluated).
            terms = EpisodeTerms()
            callbacks = CallbackList([terms, ReportProgress(self), StopWhen(self), EvaluateEvery(self, terms)])
            model.learn(total_timesteps=spec.total_timesteps, callback=callbacks, tb_log_name=self.policy_id)
        finally:
            env.close()  # the environments' subprocesses end here
        return model, terms.terms

    def validate_best(self) -> dict[str, Any] | None:
        """The chosen checkpoint beside the reference skill on the validation shapes (None when there are none)."""
        if not self.spec.validation_shapes:
            return None
        assert self.best is not None
        if self.progress is not None:  # a minute or two more at full progress: say what it is doing
            latest = {**self.curve[-1], "validating_shapes": self.spec.validation_shapes}
            self.progress(latest["timesteps"], self.spec.total_timesteps, latest)
        return validate_checkpoint(self.store, self.policy_id, self.spec, self.best["checkpoint"])

    def _upload_logs(self) -> None:
        if self.log_dir is None or not self.log_dir.exists():
            return
        for path in sorted(self.log_dir.rglob("events.out.tfevents.*")):
            rel = path.relative_to(self.log_dir).as_posix()
            self.store.put_file(f"policies/{self.policy_id}/tensorboard/{rel}", path)


def _learning_rate(p: PPOParams) -> float | Callable[[float], float]:
    """SB3 takes a constant or a function of the progress remaining (1 at the start, 0 at total_timesteps)."""
    if p.lr_schedule == "linear":
        lr = p.learning_rate
        return lambda remaining: lr * max(remaining, 0.0)  # past the total (a rollout's end) it stays at 0
    return p.learning_rate


def _summary(evaluation: dict[str, Any]) -> dict[str, Any]:
    """An evaluation without per-case outcomes except the failures (what a user looks at)."""
    out: dict[str, Any] = {"timesteps": evaluation["timesteps"], "checkpoint": evaluation["checkpoint"]}
    for name in ("residual", "reference"):
        e = evaluation[name]
        out[name] = {
            "success_rate": e["success_rate"],
            "successes": e["successes"],
            "n": e["n"],
            "failures": [o for o in e["outcomes"] if not o["success"]],
        }
    return out


def validate_checkpoint(
    store: ObjectStore, policy_id: str, spec: TrainingSpec, checkpoint: Mapping[str, Any]
) -> dict[str, Any]:
    """``rl.evaluation.validate`` of one of the policy's checkpoints (its record's ``{key, sha256, ...}``),
    unpickled only once the stored bytes match the recorded SHA-256 (``CheckpointIntegrityError`` if not)."""
    model = PPO.load(io.BytesIO(stored_checkpoint_bytes(store, policy_id, checkpoint)), device="cpu")
    library = ObjectLibrary(store) if isinstance(spec.object_distribution, LibraryObjects) else None
    return validate(SB3ResidualPolicy(model, policy_id, spec), spec, library)


def train(
    spec: TrainingSpec,
    policy_id: str,
    store: ObjectStore,
    progress: ProgressFn | None = None,
    log_dir: Path | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> PolicyRecord:
    """Train a residual policy and return its final record (``TrainingInterrupted`` once ``should_stop``)."""
    try:
        trainer = ResidualTrainer(spec, policy_id, store, progress, log_dir, should_stop)
    except Exception as exc:  # the held-out cases or the simulation could not be built: say so in the record
        update_policy_record(store, policy_id, status="failed", error=f"{type(exc).__name__}: {exc}")
        raise
    return trainer.train()
