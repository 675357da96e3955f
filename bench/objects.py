"""Object library benchmark: import time by mesh size, and superquadric fit accuracy on known shapes.

    python bench/objects.py [--fits 100] [--seed 0]

- ``import_s``: repair + convex decomposition + fit + rest poses + pictures, one process, for a mug remeshed to
  about 1k, 20k and 100k faces (the collision model is decomposed from at most ``max_input_faces``).
- Fit accuracy on ``--fits`` random superquadrics (semi-axes 2–8 cm, ε 0.2–1.8, random pose): the largest
  relative semi-axis error and the largest ε error of each fit (a1 and a2 matched either way round), medians
  over fits, for a full surface cloud with 1 mm noise and for one camera's view (0.5 m away) with 1 mm depth noise.

- On the realistic set (``dexfactory.objects.shapes``: mug, bowl, bottle, can, box with a hole, banana),
  ``--slots`` per shape under generation conditions (randomization on, the left camera at ``--size`` px; scale
  U[0.9, 1.1]; standing on even slots, lying in the most stable rest pose on odd ones): the reference skill's
  and the shipped residual's success on the same slots and seeds, and accepted demonstrations per core-minute
  against superquadrics from the default p(φ) (the same number of slots, the reference skill), in this run.
  ``trained_residual_success``: the residual trained for the set (``checkpoints/objects``, shipped), on the
  same slots; null where none is shipped.

Last line: JSON.
"""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
import argparse
import json
import statistics
import time

import numpy as np
import trimesh
from dexfactory.config import RenderConfig, SimConfig
from dexfactory.distributions import ObjectDistribution, SkillDistribution
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.objects.object_file import ObjectFile
from dexfactory.objects.object_model import build_object_model, mesh_object
from dexfactory.objects.pictures import object_panels
from dexfactory.objects.point_clouds import surface_cloud, view_cloud
from dexfactory.objects.shapes import SHAPES, mug
from dexfactory.objects.superquadric_fit import fit_superquadric
from dexfactory.rl.checkpoints import load_policy
from dexfactory.rl.policy_record import OBJECTS_POLICY_ID, SHIPPED_POLICIES, default_policy_for
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.rollout import rollout
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.grasp_skill import GraspSkill
from scipy.spatial.transform import Rotation


def _mug_with_faces(target: int) -> trimesh.Trimesh:
    mesh = mug()
    while len(mesh.faces) < target:
        mesh = mesh.subdivide()
    if len(mesh.faces) > target * 1.2:
        mesh = mesh.simplify_quadric_decimation(face_count=target)
    return mesh


def import_seconds(faces: int) -> tuple[int, float]:
    mesh = _mug_with_faces(faces)
    started = time.perf_counter()
    built = build_object_model(ObjectFile("stl", mesh=mesh), "mug")
    object_panels(built.model)
    return len(mesh.faces), time.perf_counter() - started


def fit_errors(true: ShapeParams, fitted: ShapeParams) -> tuple[float, float]:
    pairs = [(fitted.a1, fitted.a2), (fitted.a2, fitted.a1)]
    a1, a2 = min(pairs, key=lambda p: abs(p[0] - true.a1) + abs(p[1] - true.a2))
    axis = max(abs(a1 - true.a1) / true.a1, abs(a2 - true.a2) / true.a2, abs(fitted.a3 - true.a3) / true.a3)
    return axis, max(abs(fitted.eps1 - true.eps1), abs(fitted.eps2 - true.eps2))


def fit_accuracy(n: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    full, partial = [], []
    for i in range(n):
        shape = ShapeParams(*rng.uniform(0.02, 0.08, 3), *rng.uniform(0.2, 1.8, 2))
        pose = np.eye(4)
        pose[:3, :3] = Rotation.random(random_state=seed * 1000 + i).as_matrix()
        pose[:3, 3] = rng.uniform(-0.05, 0.05, 3)
        mesh = shape.mesh.copy()
        mesh.apply_transform(pose)
        points, normals = surface_cloud(mesh, 3000, rng)
        full.append(fit_errors(shape, fit_superquadric(points + rng.normal(0, 0.001, points.shape), normals).shape))
        direction = rng.normal(size=3)
        camera = pose[:3, 3] + 0.5 * direction / np.linalg.norm(direction)
        points, normals = view_cloud(mesh, camera, 6000, rng, noise_m=0.001)
        partial.append(fit_errors(shape, fit_superquadric(points, normals).shape))
    return {
        "fit_full_axis_err": statistics.median(a for a, _ in full),
        "fit_full_eps_err": statistics.median(e for _, e in full),
        "fit_partial_axis_err": statistics.median(a for a, _ in partial),
        "fit_partial_eps_err": statistics.median(e for _, e in partial),
        "fit_partial_axis_err_p90": float(np.percentile([a for a, _ in partial], 90)),
    }


def realistic_set(slots: int, seed: int, size: int) -> dict[str, object]:
    """Reference and shipped residual on the realistic shapes, and accepted per core-minute against
    superquadrics, all with the same renderer in this process."""
    config = SimConfig(render=RenderConfig(width=size, height=size))
    renderer = FrameRenderer(size, size)
    sim = GraspSimulation(config)
    policy = load_policy(None, default_policy_for(config.scene.hand, config.timing))
    assert policy is not None and policy.training is not None
    residual = GraspSkill(policy, policy.training.bounds)
    trained_policy = load_policy(None, OBJECTS_POLICY_ID) if OBJECTS_POLICY_ID in SHIPPED_POLICIES else None
    trained = (
        GraspSkill(trained_policy, trained_policy.training.bounds)
        if trained_policy and trained_policy.training
        else None
    )
    rng = np.random.default_rng(seed)
    models = {name: build_object_model(ObjectFile("stl", mesh=make()), name).model for name, make in SHAPES.items()}
    cases = []
    for name, model in models.items():
        for slot in range(slots):
            obj = mesh_object(model, object_id=name, content_sha256=name, model_id="bench",
                              scale=float(rng.uniform(0.9, 1.1)), standing=slot % 2 == 0)  # fmt: skip
            cases.append((name, obj, SkillDistribution().sample(rng, 1)[0], int(rng.integers(2**31 - 1))))
    outcome: dict[str, dict[str, list[bool]]] = {
        name: {"reference": [], "residual": [], "trained": []} for name in models
    }
    reference_s = 0.0
    for name, obj, skill, episode_seed in cases:
        started = time.process_time()
        ok = rollout(sim, obj, skill, episode_seed, renderer=renderer).success
        reference_s += time.process_time() - started
        outcome[name]["reference"].append(ok)
        outcome[name]["residual"].append(rollout(sim, obj, skill, episode_seed, grasp_skill=residual).success)
        if trained is not None:
            outcome[name]["trained"].append(rollout(sim, obj, skill, episode_seed, grasp_skill=trained).success)
    shapes = ObjectDistribution().sample(rng, len(cases))
    superquadric_s, superquadric_ok = 0.0, 0
    for k, shape in enumerate(shapes):
        started = time.process_time()
        superquadric_ok += rollout(sim, shape, cases[k][2], cases[k][3], renderer=renderer).success
        superquadric_s += time.process_time() - started
    renderer.close()

    def rate(policy_name: str) -> float:
        return sum(sum(v[policy_name]) for v in outcome.values()) / len(cases)

    accepted = sum(sum(v["reference"]) for v in outcome.values())
    return {
        "objects": len(models),
        "reference_success": round(rate("reference"), 4),
        "shipped_residual_success": round(rate("residual"), 4),
        "trained_residual_success": round(rate("trained"), 4) if trained is not None else None,
        "per_object": {n: {p: f"{sum(v[p])}/{len(v[p])}" for p in v if v[p]} for n, v in outcome.items()},
        "accepted_per_core_min": round(accepted / (reference_s / 60.0), 1),
        "superquadric_accepted_per_core_min": round(superquadric_ok / (superquadric_s / 60.0), 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fits", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--slots", type=int, default=20, help="slots per realistic shape")
    parser.add_argument("--size", type=int, default=128, help="image size of generation, px")
    args = parser.parse_args()

    import_s = {}
    for target in (1_000, 20_000, 100_000):
        faces, seconds = import_seconds(target)
        import_s[str(target)] = round(seconds, 2)
        print(f"import: {faces} faces in {seconds:.1f} s")
    started = time.perf_counter()
    accuracy = fit_accuracy(args.fits, args.seed)
    print(f"fit: {2 * args.fits} fits in {time.perf_counter() - started:.0f} s: {accuracy}")
    started = time.perf_counter()
    realistic = realistic_set(args.slots, args.seed, args.size)
    print(f"realistic set: {time.perf_counter() - started:.0f} s: {realistic}")
    result = {"import_s": import_s, **{k: round(v, 4) for k, v in accuracy.items()}, **realistic}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
