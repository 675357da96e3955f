"""Held-out evaluation: success of a residual policy and of the reference skill on the *same* episodes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexfactory.geometry.mesh_object import GraspedObject
from dexfactory.objects.library import ObjectLibrary, draw_objects
from dexfactory.rl.spec import TrainingSpec
from dexfactory.sim.rollout import rollout
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.grasp_skill import GraspSkill, ResidualPolicy
from dexfactory.skill.params import SkillParams


@dataclass(frozen=True)
class EvalCase:
    shape: GraspedObject
    skill: SkillParams
    episode_seed: int


def eval_cases(
    spec: TrainingSpec, n: int | None = None, seed: int | None = None, library: ObjectLibrary | None = None
) -> list[EvalCase]:
    """A fixed held-out set drawn from the training distributions with the eval seed (not the training seed);
    ``library`` finds a spec's library objects."""
    n = spec.eval_shapes if n is None else n
    rng = np.random.default_rng(spec.eval_seed if seed is None else seed)
    shapes = draw_objects(spec.object_distribution, rng, n, library)
    skills = spec.skill_distribution.sample(rng, n)
    seeds = rng.integers(0, 2**31 - 1, n)
    return [EvalCase(s, z, int(e)) for s, z, e in zip(shapes, skills, seeds, strict=True)]


def evaluate(
    policy: ResidualPolicy | None, cases: list[EvalCase], spec: TrainingSpec, sim: GraspSimulation | None = None
) -> dict[str, Any]:
    """Success rate and per-case outcomes (shape, verdict) of the skill with this residual (None: reference)."""
    sim = sim or GraspSimulation(spec.sim_config)
    skill = GraspSkill(policy, spec.bounds)
    outcomes = []
    for case in cases:
        ep = rollout(sim, case.shape, case.skill, case.episode_seed, grasp_skill=skill)
        outcomes.append({"shape": case.shape.to_dict(), "skill": case.skill.to_dict(), "seed": case.episode_seed,
                         "success": ep.success, "reason": ep.verdict.reason,
                         "lift_height_m": ep.verdict.lift_height_m})  # fmt: skip
    successes = sum(bool(o["success"]) for o in outcomes)
    return {
        "success_rate": successes / max(1, len(cases)),
        "successes": successes,
        "n": len(cases),
        "outcomes": outcomes,
    }


def validate(policy: ResidualPolicy, spec: TrainingSpec, library: ObjectLibrary | None = None) -> dict[str, Any]:
    """The chosen residual and the reference skill on ``spec.validation_shapes`` fresh shapes that checkpoint
    selection never saw (the selection's own figure is the best of many tries, so it flatters the residual)."""
    cases = eval_cases(spec, n=spec.validation_shapes, seed=spec.validation_seed, library=library)
    sim = GraspSimulation(spec.sim_config)
    reference, residual = evaluate(None, cases, spec, sim), evaluate(policy, cases, spec, sim)
    fixed, lost = fixed_and_lost(reference, residual)
    return {
        "seed": spec.validation_seed,
        "n": len(cases),
        "residual_success": residual["success_rate"],
        "reference_success": reference["success_rate"],
        "fixed": fixed,
        "lost": lost,
    }


def fixed_and_lost(reference: dict[str, Any], residual: dict[str, Any]) -> tuple[int, int]:
    """Of the same cases, how many the residual grasps where the reference fails, and the reverse."""
    pairs = list(zip(reference["outcomes"], residual["outcomes"], strict=True))
    fixed = sum(bool(f["success"] and not r["success"]) for r, f in pairs)
    return fixed, sum(bool(r["success"] and not f["success"]) for r, f in pairs)
