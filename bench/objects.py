"""Object library benchmark: import time by mesh size, and superquadric fit accuracy on known shapes.

    python bench/objects.py [--fits 100] [--seed 0]

- ``import_s``: repair + convex decomposition + fit + rest poses + pictures, one process, for a mug remeshed to
  about 1k, 20k and 100k faces (the collision model is decomposed from at most ``max_input_faces``).
- Fit accuracy on ``--fits`` random superquadrics (semi-axes 2–8 cm, ε 0.2–1.8, random pose): the largest
  relative semi-axis error and the largest ε error of each fit (a1 and a2 matched either way round), medians
  over fits, for a full surface cloud with 1 mm noise and for one camera's view (0.5 m away) with 1 mm depth noise.

The realistic-set figures (grasp success of the reference, shipped and trained residuals on library objects)
come once jobs run on library objects; until then their keys are null. Last line: JSON.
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
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.objects.object_file import ObjectFile
from dexfactory.objects.object_model import build_object_model
from dexfactory.objects.pictures import object_panels
from dexfactory.objects.point_clouds import surface_cloud, view_cloud
from dexfactory.objects.shapes import SHAPES, mug
from dexfactory.objects.superquadric_fit import fit_superquadric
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fits", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import_s = {}
    for target in (1_000, 20_000, 100_000):
        faces, seconds = import_seconds(target)
        import_s[str(target)] = round(seconds, 2)
        print(f"import: {faces} faces in {seconds:.1f} s")
    started = time.perf_counter()
    accuracy = fit_accuracy(args.fits, args.seed)
    print(f"fit: {2 * args.fits} fits in {time.perf_counter() - started:.0f} s: {accuracy}")
    result = {
        "import_s": import_s,
        **{k: round(v, 4) for k, v in accuracy.items()},
        "objects": len(SHAPES),
        "reference_success": None,
        "shipped_residual_success": None,
        "trained_residual_success": None,
        "accepted_per_core_min": None,
        "superquadric_accepted_per_core_min": None,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
