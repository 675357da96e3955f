"""Residual RL benchmark: train (or load) a residual policy and compare it with the reference skill on the
same held-out shapes and seeds.

    python bench/rl.py [--timesteps N] [--max-minutes M] [--seed S] [--eval-shapes 200]
    python bench/rl.py --eval-only [--checkpoint PATH] [--eval-shapes 200]

Training follows the shipped default's recipe (the spec in ``checkpoints/default/policy.json``: the same PPO
settings, bounds, replay, budget and held-out set), with the options above overriding it. ``--eval-only``
evaluates the shipped default checkpoint or the one named. ``train_wall_s`` is the wall time until the
evaluated (best) checkpoint. Writes a learning-curve PNG (training) and prints, last, one JSON line.
"""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
import argparse
import collections
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from dexfactory.rl.checkpoints import SB3ResidualPolicy
from dexfactory.rl.env import GraspResidualEnv
from dexfactory.rl.evaluation import eval_cases, evaluate
from dexfactory.rl.policy_record import SHIPPED_DEFAULT, shipped_record
from dexfactory.rl.spec import TrainingSpec

#: Held-out evaluation uses a seed no training run uses.
BENCH_EVAL_SEED = 2026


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
    reasons = collections.Counter(str(o["reason"]).split(" (")[0] for o in fails)
    eps1 = [o["shape"]["eps1"] for o in fails]  # type: ignore[index]
    thin = sum(min(o["shape"]["a1"], o["shape"]["a2"]) < 0.025 for o in fails)  # type: ignore[index]
    return {
        "failures": len(fails),
        "reasons": dict(reasons),
        "pointed_eps1_over_1.2": sum(e > 1.2 for e in eps1),
        "thin_under_2.5cm": thin,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--eval-only", action="store_true")
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_DEFAULT / "model.zip")
    parser.add_argument("--eval-shapes", type=int, default=200)
    parser.add_argument("--timesteps", type=int, help="PPO steps (default: the recipe's)")
    parser.add_argument("--max-minutes", type=float, help="wall-time budget (default: the recipe's)")
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out/bench-rl"))
    args = parser.parse_args()
    from stable_baselines3 import PPO

    result: dict[str, object] = {}
    shipped = shipped_record()
    if shipped is None:
        raise SystemExit(f"no complete shipped default in {SHIPPED_DEFAULT}: its recipe is what this bench trains by")
    recipe = shipped.spec
    overrides: dict[str, object] = {"n_envs": args.n_envs, "seed": args.seed}
    if args.timesteps is not None:
        overrides["total_timesteps"] = args.timesteps
    if args.max_minutes is not None:
        overrides["max_wall_s"] = args.max_minutes * 60
    train_spec = TrainingSpec.model_validate({**recipe.model_dump(), **overrides})
    if args.eval_only:
        if not args.checkpoint.is_file():
            raise SystemExit(
                f"no checkpoint at {args.checkpoint}; train one (dexfactory train-residual) or pass --checkpoint"
            )
        model = PPO.load(args.checkpoint, device="cpu")
        record_path = args.checkpoint.with_name("policy.json")
        if record_path.is_file():
            record = json.loads(record_path.read_text())
            result["train_timesteps"] = record.get("checkpoint", {}).get("timesteps")
            # Wall time until this checkpoint was evaluated (a record exported mid-run has no total).
            best = record.get("best") or {}
            same = best.get("checkpoint", {}).get("key") == record.get("checkpoint", {}).get("key")
            result["train_wall_s"] = best.get("wall_s") if same else record.get("train_wall_s")
            train_spec = TrainingSpec.model_validate(record["spec"])
    else:
        from dexfactory.storage import LocalStore

        from services.rl_trainer.trainer import train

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

    cases = eval_cases(train_spec, n=args.eval_shapes, seed=BENCH_EVAL_SEED)
    print(f"evaluating on {len(cases)} held-out shapes (reference, then residual) ...", flush=True)
    reference = evaluate(None, cases, train_spec)
    residual = evaluate(SB3ResidualPolicy(model, "bench", train_spec), cases, train_spec)
    lost = [r["success"] and not f["success"] for r, f in zip(reference["outcomes"], residual["outcomes"], strict=True)]
    fixed = [
        f["success"] and not r["success"] for r, f in zip(reference["outcomes"], residual["outcomes"], strict=True)
    ]
    result.update({
        "eval_shapes": len(cases),
        "reference_success_rate": reference["success_rate"],
        "residual_success_rate": residual["success_rate"],
        "fixed_by_residual": int(sum(fixed)), "lost_by_residual": int(sum(lost)),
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
