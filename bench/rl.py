"""Residual RL benchmark: train (or load) a residual policy and compare it with the reference skill on the
same fresh shapes, approaches and seeds, under the conditions generation jobs run in.

    python bench/rl.py [--hand shadow_hand] [--timesteps N] [--max-minutes M] [--seed S] [--eval-shapes 200]
    python bench/rl.py --eval-only [--hand shadow_lite] [--checkpoint PATH] [--eval-shapes 200]
        [--randomization generation|off] [--eval-seed K]

Training follows the recipe of the hand's shipped policy (the spec in its ``policy.json``: the same PPO
settings, bounds, replay, budget), with the options above overriding it. ``--eval-only`` evaluates the
hand's shipped checkpoint or the one named. The final figure is measured on ``--eval-seed`` (by default a
test seed that no training run's checkpoint selection uses), with the jobs' own physics and success filter
and, unless ``--randomization off`` (the old, centred view), the jobs' domain randomization.
``train_wall_s`` is the wall time until the evaluated (best) checkpoint. Writes a learning-curve PNG
(training) and prints, last, one JSON line.
"""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
import argparse
import collections
import json
import re
import tempfile
import time
from pathlib import Path

import numpy as np
from dexfactory.config import RandomizationConfig, SceneConfig, SuccessConfig
from dexfactory.rl.checkpoints import SB3ResidualPolicy
from dexfactory.rl.env import GraspResidualEnv
from dexfactory.rl.evaluation import eval_cases, evaluate, fixed_and_lost
from dexfactory.rl.policy_record import SHIPPED_POLICIES, default_policy_for, shipped_record
from dexfactory.rl.spec import TrainingSpec
from dexfactory.sim.hand import HAND_VARIANTS
from dexfactory.skill.timing import SkillTiming

#: The final figure's shapes, approaches and seeds: a test seed no checkpoint selection uses (training selects
#: on ``TrainingSpec.eval_seed``; the bench's earlier seed, 2026, accepted four recipes and is spent).
TEST_SEED = 20261219


def env_steps_per_s(n_envs: int, steps: int = 600) -> float:
    """Random-residual environment steps per second: one env in-process, or n_envs in subprocesses."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    cls = SubprocVecEnv if n_envs > 1 else DummyVecEnv
    kwargs = {"start_method": "fork"} if n_envs > 1 else None
    env = make_vec_env(GraspResidualEnv, n_envs=n_envs, seed=0, vec_env_cls=cls, vec_env_kwargs=kwargs)
    rng = np.random.default_rng(0)
    shape = (n_envs, *(env.action_space.shape or ()))
    env.reset()
    env.step(rng.uniform(-0.2, 0.2, shape).astype(np.float32))
    start = time.perf_counter()
    for _ in range(steps // n_envs):
        env.step(rng.uniform(-0.2, 0.2, shape).astype(np.float32))
    rate = (steps // n_envs) * n_envs / (time.perf_counter() - start)
    env.close()
    return rate


def failure_summary(outcomes: list[dict[str, object]]) -> dict[str, object]:
    fails = [o for o in outcomes if not o["success"]]
    # "slipped 2.3 cm in the palm" and "slipped 3.1 cm in the palm" are one reason
    reasons = collections.Counter(re.sub(r"\d+(\.\d+)?", "#", str(o["reason"]).split(" (")[0]) for o in fails)
    eps1 = [o["shape"]["eps1"] for o in fails]  # type: ignore[index]
    thin = sum(min(o["shape"]["a1"], o["shape"]["a2"]) < 0.025 for o in fails)  # type: ignore[index]
    return {
        "failures": len(fails),
        "reasons": dict(reasons),
        "pointed_eps1_over_1.2": sum(e > 1.2 for e in eps1),
        "thin_under_2.5cm": thin,
    }


def shipped_policy_id(hand: str) -> str:
    """The shipped policy a job of this hand would get, else the one trained for it (even if it lost)."""
    chosen = default_policy_for(hand, SkillTiming())
    if chosen in SHIPPED_POLICIES:
        return chosen
    for policy_id in SHIPPED_POLICIES:
        record = shipped_record(policy_id)
        if record is not None and record.spec.scene.hand == hand:
            return policy_id
    raise SystemExit(f"no shipped policy for the {hand}")


def generation_conditions(spec: TrainingSpec, randomization: str) -> TrainingSpec:
    """The spec with the jobs' physics and success filter of its hand, and their randomization (or none)."""
    return spec.model_copy(
        update={
            "scene": SceneConfig(hand=spec.scene.hand),
            "success": SuccessConfig(),
            "randomization": RandomizationConfig() if randomization == "generation" else RandomizationConfig.off(),
        }
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--eval-only", action="store_true")
    parser.add_argument("--hand", choices=HAND_VARIANTS, default="shadow_hand")
    parser.add_argument("--checkpoint", type=Path, help="default: the hand's shipped checkpoint")
    parser.add_argument("--eval-shapes", type=int, default=200)
    parser.add_argument("--eval-seed", type=int, default=TEST_SEED)
    parser.add_argument("--randomization", choices=("generation", "off"), default="generation")
    parser.add_argument("--timesteps", type=int, help="PPO steps (default: the recipe's)")
    parser.add_argument("--max-minutes", type=float, help="wall-time budget (default: the recipe's)")
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out/bench-rl"))
    args = parser.parse_args()
    from stable_baselines3 import PPO

    result: dict[str, object] = {"hand": args.hand, "randomization": args.randomization, "eval_seed": args.eval_seed}
    shipped_id = shipped_policy_id(args.hand)
    shipped = shipped_record(shipped_id)
    if shipped is None:
        raise SystemExit(
            f"no complete shipped policy in {SHIPPED_POLICIES[shipped_id]}: its recipe is what this bench uses"
        )
    checkpoint = args.checkpoint or SHIPPED_POLICIES[shipped_id] / "model.zip"
    recipe = shipped.spec
    overrides: dict[str, object] = {"n_envs": args.n_envs, "seed": args.seed, "scene": SceneConfig(hand=args.hand)}
    if args.timesteps is not None:
        overrides["total_timesteps"] = args.timesteps
    if args.max_minutes is not None:
        overrides["max_wall_s"] = args.max_minutes * 60
    train_spec = TrainingSpec.model_validate({**recipe.model_dump(), **overrides})
    if args.eval_only:
        if not checkpoint.is_file():
            raise SystemExit(
                f"no checkpoint at {checkpoint}; train one (dexfactory train-residual) or pass --checkpoint"
            )
        model = PPO.load(checkpoint, device="cpu")
        record_path = checkpoint.with_name("policy.json")
        if record_path.is_file():
            record = json.loads(record_path.read_text())
            result["train_timesteps"] = record.get("checkpoint", {}).get("timesteps")
            # Wall time until this checkpoint was evaluated (a record exported mid-run has no total).
            best = record.get("best") or {}
            same = best.get("checkpoint", {}).get("key") == record.get("checkpoint", {}).get("key")
            result["train_wall_s"] = best.get("wall_s") if same else record.get("train_wall_s")
            train_spec = TrainingSpec.model_validate(record["spec"])
    else:
        from dexfactory.rl.train import train
        from dexfactory.storage import LocalStore

        args.out.mkdir(parents=True, exist_ok=True)
        store = LocalStore(Path(tempfile.mkdtemp(prefix="dexfactory-rl-")))
        record = train(train_spec, "bench", store, log_dir=args.out / "tensorboard")
        best = record.best or {}
        result["train_wall_s"] = best["wall_s"]
        result["train_run_wall_s"] = record.train_wall_s
        result["train_timesteps"] = best["timesteps"]
        (args.out / "learning_curve.png").write_bytes(store.get_bytes("policies/bench/learning_curve.png"))
        result["learning_curve_png"] = str(args.out / "learning_curve.png")
        assert record.checkpoint is not None
        model = PPO.load(store.root / record.checkpoint.key, device="cpu")

    if args.eval_seed in (train_spec.eval_seed, train_spec.validation_seed):
        raise SystemExit(f"--eval-seed {args.eval_seed} is a seed training selects or validates on; pick another")
    eval_spec = generation_conditions(train_spec, args.randomization)
    cases = eval_cases(eval_spec, n=args.eval_shapes, seed=args.eval_seed)
    print(f"evaluating on {len(cases)} fresh shapes (reference, then residual) ...", flush=True)
    reference = evaluate(None, cases, eval_spec)
    residual = evaluate(SB3ResidualPolicy(model, "bench", train_spec), cases, eval_spec)
    fixed, lost = fixed_and_lost(reference, residual)
    result.update({
        "eval_shapes": len(cases),
        "reference_success_rate": reference["success_rate"],
        "residual_success_rate": residual["success_rate"],
        "residual_minus_reference_points": 100 * (residual["success_rate"] - reference["success_rate"]),
        "fixed_by_residual": fixed, "lost_by_residual": lost,
        "residual_failures": failure_summary(residual["outcomes"]),
        "reference_failures": failure_summary(reference["outcomes"]),
        "env_steps_per_s": env_steps_per_s(1),
        "vec_env_steps_per_s": env_steps_per_s(args.n_envs),
    })  # fmt: skip
    print(
        f"reference {reference['success_rate']:.1%}, residual {residual['success_rate']:.1%} on the same shapes "
        f"({result['fixed_by_residual']} fixed, {result['lost_by_residual']} lost)"
    )
    print(f"still failing with the residual: {result['residual_failures']}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
