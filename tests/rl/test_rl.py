"""Residual RL: the environment, the reward terms, training through the rl queue, generating with it."""

import uuid
from pathlib import Path

import numpy as np
import pytest
from dexfactory.config import RenderConfig, SceneConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec
from dexfactory.generation.shard import run_shard
from dexfactory.jobs.queue import TRAIN_TASK
from dexfactory.rl.checkpoints import PolicyNotFoundError, load_policy
from dexfactory.rl.env import GraspResidualEnv
from dexfactory.rl.policy_record import policy_record_key, update_policy_record
from dexfactory.rl.reward import r_dist, r_force, r_pick, r_success
from dexfactory.rl.spec import PPOParams, RewardWeights, TrainingSpec
from dexfactory.sim.rollout import rollout
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.storage import LocalStore
from gymnasium.utils.env_checker import check_env
from redis import Redis
from rq import Queue, SimpleWorker
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from services.tasks import TASKS

TINY = TrainingSpec(
    total_timesteps=128,
    n_envs=1,
    ppo=PPOParams(n_steps=64, batch_size=32, n_epochs=1),
    eval_every_timesteps=64,
    eval_shapes=2,
    validation_shapes=3,
)


def one_trajectory_job(policy: str, dataset: str, attempts: int) -> GenerationSpec:
    return GenerationSpec(
        num_trajectories=1,
        shard_size=1,
        policy=policy,
        render=RenderConfig(enabled=False),
        dataset=DatasetTarget(id=dataset),
        max_attempts_per_trajectory=attempts,
    )


def test_env_passes_gymnasium_and_sb3_checkers() -> None:
    check_env(GraspResidualEnv(), skip_render_check=True)
    sb3_check_env(GraspResidualEnv(), warn=False)


def test_the_shape_is_observed_only_when_the_spec_asks() -> None:
    plain, shaped = GraspResidualEnv(), GraspResidualEnv(TrainingSpec(shape_in_observation=True))
    assert shaped.observation_space.shape[0] == plain.observation_space.shape[0] + 5  # type: ignore[index]
    obs, info = shaped.reset(seed=3)
    shape = info["shape"]
    np.testing.assert_allclose(obs[-5:], [shape.a1, shape.a2, shape.a3, shape.eps1, shape.eps2], rtol=1e-6)
    check_env(shaped, skip_render_check=True)


def test_reward_terms() -> None:
    w = RewardWeights()
    targets = np.zeros((5, 3))
    far, near = r_dist(np.full((5, 3), 0.05), targets, w), r_dist(np.full((5, 3), 0.01), targets, w)
    assert far < near < 0.0 and r_dist(targets, targets, w) == 0.0
    assert r_pick(0.0, w) == 0.0 and r_pick(w.pick_height_m - 1e-4, w) == 0.0 and r_pick(0.08, w) == w.pick
    forces = np.zeros((5, 3))
    forces[:2, 2] = 2.0  # two fingertips pressing 2 N
    forces[2, 2] = 500.0  # one crushing: outside the stable band
    assert r_force(forces, w) == pytest.approx(w.force * 2 / 5)
    assert r_success(True, w) == w.success and r_success(False, w) == 0.0


def test_reward_weights_default_to_the_spec_and_validate() -> None:
    assert TrainingSpec().reward == RewardWeights()
    assert RewardWeights().model_dump() == {
        "dist": 2.0, "force": 0.2, "force_band_n": (0.2, 20.0), "pick": 1.0, "pick_height_m": 0.03, "success": 5.0,
        "action_rate": 0.25,
    }  # fmt: skip
    with pytest.raises(ValueError, match="force_band_n"):
        RewardWeights(force_band_n=(5.0, 1.0))
    spec = TrainingSpec(reward=RewardWeights(pick=0.5))
    assert TrainingSpec.model_validate(spec.model_dump(mode="json")).reward.pick == 0.5


def test_the_env_pays_the_weights_of_its_training_spec() -> None:
    """Only the success bonus weighted: the episode's return is that bonus exactly when the filter accepts."""
    only_success = RewardWeights(dist=0.0, force=0.0, pick=0.0, success=7.0)
    env = GraspResidualEnv(TrainingSpec(reward=only_success))
    env.reset(seed=1)
    rewards, done, info = [], False, {}
    while not done:
        _, reward, done, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
        rewards.append(reward)
    assert rewards[:-1] == [0.0] * (len(rewards) - 1)
    assert rewards[-1] == (7.0 if info["is_success"] else 0.0)


def test_the_action_rate_penalty_charges_each_change_of_the_residual() -> None:
    """Only the action-rate weight: a steady residual costs nothing after its first step, a swinging one
    pays w · mean((a_t − a_{t−1})²) every step."""
    env = GraspResidualEnv(TrainingSpec(reward=RewardWeights(dist=0.0, force=0.0, pick=0.0, success=0.0)))
    n = env.action_space.shape[0]  # type: ignore[index]
    env.reset(seed=1)
    steady = [env.step(np.full(n, 0.5, np.float32))[1] for _ in range(3)]
    assert steady == [pytest.approx(-0.25 * 0.25), 0.0, 0.0]
    swinging = [env.step(np.full(n, sign, np.float32))[1] for sign in (-0.5, 0.5, -0.5)]
    assert swinging == [pytest.approx(-0.25 * 1.0)] * 3
    env.reset(seed=2)  # a new episode starts from a zero residual again
    assert env.step(np.full(n, 2.0, np.float32))[1] == pytest.approx(-0.25 * 1.0)  # clipped to 1 first


def test_reward_follows_the_episode() -> None:
    env = GraspResidualEnv()
    env.reset(seed=1)
    terms, lifts = [], []
    done = False
    while not done:
        _, _, done, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
        terms.append(info["reward_terms"])
        lifts.append(info["lift_m"])
    dists = [t["r_dist"] for t in terms]
    assert max(dists[10:25]) > dists[0]  # the fingertips close in on the predicted contacts
    for t, lift in zip(terms[:-1], lifts[:-1], strict=True):
        assert (t["r_pick"] > 0) == (lift >= RewardWeights().pick_height_m)
    assert info["is_success"] == (terms[-1]["r_pick"] >= RewardWeights().success)


@pytest.mark.parametrize(
    ("shape", "skill", "episode_seed"),
    [
        ((0.03, 0.03, 0.06, 0.2, 0.2), (90.0, 0.0), 0),
        ((0.0317, 0.0345, 0.0504, 1.039, 1.382), (71.13, -7.47), 1049283240),  # the reference skill fails it
    ],
)
def test_env_and_rollout_share_the_task_measurement(
    shape: tuple[float, ...], skill: tuple[float, float], episode_seed: int
) -> None:
    """A zero residual in the env is the reference rollout: same lift per step, same verdict."""
    from dexfactory.geometry.superquadric import ShapeParams
    from dexfactory.skill.params import SkillParams

    phi, z = ShapeParams(*shape), SkillParams(*skill)
    env = GraspResidualEnv()
    env.reset(seed=0, options={"shape": phi, "skill": z, "episode_seed": episode_seed})
    lifts, done, info = [], False, {}
    while not done:
        _, _, done, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
        lifts.append(info["lift_m"])
    episode = rollout(GraspSimulation(env.training.sim_config), phi, z, episode_seed)
    assert info["is_success"] == episode.success
    assert info["verdict"] == episode.verdict
    np.testing.assert_allclose(lifts, episode.lift_m, atol=1e-9)


def test_same_seed_same_rollout() -> None:
    a, b = GraspResidualEnv(), GraspResidualEnv()
    oa, _ = a.reset(seed=9)
    ob, _ = b.reset(seed=9)
    np.testing.assert_array_equal(oa, ob)
    actions = np.random.default_rng(0).uniform(-1, 1, (12, *a.action_space.shape)).astype(np.float32)
    for act in actions:
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1] == rb[1]


def test_failed_cases_are_replayed_until_they_succeed() -> None:
    from dexfactory.geometry.superquadric import ShapeParams
    from dexfactory.rl.spec import HardEpisodeReplay
    from dexfactory.skill.params import SkillParams

    env = GraspResidualEnv(TrainingSpec(replay=HardEpisodeReplay(prob=1.0)))
    # A short, pointed shape the reference skill does not lift (found on fresh draws from p(φ) and p(z)).
    hard = ShapeParams(0.042722203, 0.022160817, 0.053002069, 1.71017314, 1.89149714)
    skill = SkillParams(elevation_deg=80.974356, azimuth_deg=-61.365987)
    env.reset(seed=0, options={"shape": hard, "skill": skill, "episode_seed": 1190727595})
    done, info = False, {}
    while not done:
        _, _, done, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    assert not info["is_success"] and not info["replayed"]
    assert env.hard_cases == 1
    _, info = env.reset()
    assert info["replayed"] and info["shape"] == hard and info["skill"] == skill
    env._remember(success=True)  # a replayed case that succeeds leaves the buffer
    assert env.hard_cases == 0
    _, info = env.reset()
    assert not info["replayed"] and info["shape"] != hard


def test_training_through_the_rl_queue_writes_a_usable_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dexfactory.settings import get_settings

    monkeypatch.setenv("DEXFACTORY_STORE_URI", str(tmp_path / "store"))
    monkeypatch.setenv("DEXFACTORY_REDIS_URL", "redis://127.0.0.1:6379/14")
    get_settings.cache_clear()
    try:
        redis = Redis.from_url("redis://127.0.0.1:6379/14")
        # A queue of its own (not the whole DB), so concurrent test runs never see each other's jobs.
        queue = Queue(f"rl-test-{uuid.uuid4().hex[:12]}", connection=redis)
        # As the API does: the record first (queued, with its spec), then only the id on the queue.
        update_policy_record(LocalStore(tmp_path / "store"), "tiny", status="queued", spec=TINY.model_dump(mode="json"))
        job = queue.enqueue(TASKS[TRAIN_TASK], "tiny", job_timeout=600)
        SimpleWorker([queue], connection=redis).work(burst=True)
        job.refresh()
        assert job.get_status() == "finished", job.latest_result()
        store = LocalStore(tmp_path / "store")
        record = store.get_json(policy_record_key("tiny"))
        assert record["status"] == "succeeded" and record["timesteps_done"] == 128
        for field in ("spec", "code_version", "checkpoint", "learning_curve", "evaluations", "best", "train_wall_s"):
            assert record[field] is not None, field
        assert record["checkpoint"]["sha256"] and store.exists(record["checkpoint"]["key"])
        point = record["learning_curve"][-1]
        assert {"residual_success", "reference_success", "timesteps"} <= set(point)
        assert store.exists("policies/tiny/learning_curve.png")
        # The chosen checkpoint is measured once more, beside the reference, on shapes selection never saw.
        validation = record["validation"]
        assert validation["n"] == 3 and validation["seed"] == TINY.validation_seed != TINY.eval_seed
        gained = validation["residual_success"] - validation["reference_success"]
        assert validation["fixed"] - validation["lost"] == round(gained * 3)
        assert job.meta["progress"]["timesteps"] == 128
        assert job.meta["progress"]["validating_shapes"] == 3  # the last step said what it was doing

        # A sim worker generates with it: same shard code, the policy loaded from the store by id.
        policy = load_policy(store, "tiny")
        assert policy is not None
        spec = one_trajectory_job("tiny", "with-policy", attempts=2)
        shard = run_shard(spec, "job-p", 0, store, policy=policy)
        assert shard["episodes"] and all(e["policy"] == "tiny" for e in shard["episodes"])
        assert policy.training is not None and policy.training.bounds == TINY.bounds  # generation uses its bounds
        lite = spec.model_copy(update={"scene": SceneConfig(hand="shadow_lite"), "dataset": DatasetTarget(id="lite")})
        with pytest.raises(ValueError, match="trained for another hand or skill timing"):
            run_shard(lite, "job-lite", 0, store, policy=policy)
        with pytest.raises(PolicyNotFoundError, match="no policy 'missing'"):
            load_policy(store, "missing")
        job.delete()
        queue.delete(delete_jobs=True)
    finally:
        get_settings.cache_clear()


def test_training_stops_at_its_wall_time_budget(tmp_path: Path) -> None:
    from dexfactory.rl.train import train

    spec = TINY.model_copy(update={"total_timesteps": 100_000, "eval_every_timesteps": 100_000, "max_wall_s": 3.0})
    record = train(spec, "budget", LocalStore(tmp_path)).model_dump(mode="json")
    assert record["status"] == "succeeded" and 0 < record["timesteps_done"] < 100_000
    assert record["train_wall_s"] < 60  # the budget, PPO's last update and one evaluation
    assert record["best"]["timesteps"] == record["timesteps_done"]  # the last evaluation after the stop


def test_linear_learning_rate_decays_over_the_run(tmp_path: Path) -> None:
    from dexfactory.rl.train import train
    from stable_baselines3 import PPO

    spec = TINY.model_copy(update={"ppo": TINY.ppo.model_copy(update={"lr_schedule": "linear"})})
    store = LocalStore(tmp_path)
    record = train(spec, "linear", store).model_dump(mode="json")
    model = PPO.load(store.root / record["checkpoint"]["key"], device="cpu")
    # Each update runs at lr × the fraction of steps remaining: after 64 of 128 steps, half the initial lr.
    assert model.policy.optimizer.param_groups[0]["lr"] <= spec.ppo.learning_rate * 0.5
    assert record["spec"]["ppo"]["lr_schedule"] == "linear"


def test_a_policy_trained_on_the_shape_evaluates_and_generates(tmp_path: Path) -> None:
    from dexfactory.rl.train import train

    store = LocalStore(tmp_path)
    record = train(TINY.model_copy(update={"shape_in_observation": True}), "shaped", store).model_dump(mode="json")
    assert record["status"] == "succeeded" and record["spec"]["shape_in_observation"] is True
    policy = load_policy(store, "shaped")
    assert policy is not None and policy.observes_shape
    spec = one_trajectory_job("shaped", "shaped", attempts=1)
    assert run_shard(spec, "job-s", 0, store, policy=policy)["attempted"] == 1


def test_auto_trusts_the_validation_over_the_selection_s_own_figure() -> None:
    from dexfactory.rl.policy_record import PolicyRecord

    # Selection keeps the best of many evaluations on the same shapes, so its figure flatters the residual.
    chosen = {"residual_success": 0.77, "reference_success": 0.73}
    record = PolicyRecord(policy_id="p", status="succeeded", spec=TINY, best=chosen)
    assert record.beats_reference()  # no validation yet: the selection's figure is all there is
    lost = {"seed": 54321, "n": 200, "residual_success": 0.77, "reference_success": 0.78, "fixed": 7, "lost": 9}
    assert not record.model_copy(update={"validation": lost}).beats_reference()
    won = {**lost, "residual_success": 0.885, "fixed": 21, "lost": 1}
    assert record.model_copy(update={"validation": won}).beats_reference()


def test_validation_shapes_are_not_the_selection_s() -> None:
    with pytest.raises(ValueError, match=r"validation_seed \(7\) must differ from eval_seed"):
        TrainingSpec(eval_seed=7, validation_seed=7)
    assert TrainingSpec(eval_seed=7, validation_seed=7, validation_shapes=0).validation_shapes == 0


def test_validate_policy_measures_a_run_trained_without_validation(tmp_path: Path) -> None:
    from dexfactory.cli import app
    from dexfactory.rl.train import train
    from typer.testing import CliRunner

    store = LocalStore(tmp_path)
    assert train(TINY.model_copy(update={"validation_shapes": 0}), "unvalidated", store).validation is None
    args = ["validate-policy", "--policy-id", "unvalidated", "--store", str(tmp_path)]
    refused = CliRunner().invoke(app, args)
    assert refused.exit_code == 2 and "pass --shapes N" in refused.output
    done = CliRunner().invoke(app, [*args, "--shapes", "2"])
    assert done.exit_code == 0, done.output
    validation = store.get_json(policy_record_key("unvalidated"))["validation"]
    assert validation["n"] == 2 and f"on 2 fresh shapes (seed {TINY.validation_seed}" in done.output
    missing = CliRunner().invoke(app, ["validate-policy", "--policy-id", "nope", "--store", str(tmp_path)])
    assert missing.exit_code == 2 and "no policy 'nope'" in missing.output
    # A checkpoint is a pickle: one whose bytes are not the recorded ones is refused before it is loaded.
    best_key = store.get_json(policy_record_key("unvalidated"))["best"]["checkpoint"]["key"]
    store.put_bytes(best_key, b"not the archive the trainer saved")
    damaged = CliRunner().invoke(app, [*args, "--shapes", "3"])
    assert damaged.exit_code == 1 and "is not its record's" in damaged.output
    assert store.get_json(policy_record_key("unvalidated"))["validation"] == validation  # unchanged
