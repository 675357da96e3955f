"""The superquadric fit recovers known shapes from full and one-sided clouds, and refuses what cannot be fitted."""

import numpy as np
import pytest
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.objects.point_clouds import surface_cloud, view_cloud
from dexfactory.objects.superquadric_fit import FitError, fit_superquadric
from scipy.spatial.transform import Rotation

KNOWN = [ShapeParams(0.03, 0.05, 0.07, 0.4, 1.2), ShapeParams(0.06, 0.035, 0.045, 1.3, 0.5)]


def _placed(shape: ShapeParams, seed: int):
    mesh = shape.mesh.copy()
    pose = np.eye(4)
    pose[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    pose[:3, 3] = [0.02, -0.01, 0.05]
    mesh.apply_transform(pose)
    return mesh, pose


def _errors(true: ShapeParams, fitted: ShapeParams) -> tuple[float, float]:
    """Largest relative semi-axis error and largest exponent error, a1 and a2 matched either way round (a
    quarter turn about z swaps them and describes the same solid)."""
    pairs = [(fitted.a1, fitted.a2), (fitted.a2, fitted.a1)]
    a1, a2 = min(pairs, key=lambda p: abs(p[0] - true.a1) + abs(p[1] - true.a2))
    axis = max(abs(a1 - true.a1) / true.a1, abs(a2 - true.a2) / true.a2, abs(fitted.a3 - true.a3) / true.a3)
    return axis, max(abs(fitted.eps1 - true.eps1), abs(fitted.eps2 - true.eps2))


@pytest.mark.parametrize("index", range(len(KNOWN)))
def test_a_full_noisy_cloud_gives_back_the_shape_and_its_pose(index: int) -> None:
    rng = np.random.default_rng(index)
    mesh, pose = _placed(KNOWN[index], index)
    points, normals = surface_cloud(mesh, 3000, rng)
    fit = fit_superquadric(points + rng.normal(0, 0.001, points.shape), normals)
    axis, eps = _errors(KNOWN[index], fit.shape)
    assert axis < 0.05 and eps < 0.15, (fit.shape, axis, eps)
    assert np.linalg.norm(fit.centre - pose[:3, 3]) < 0.003
    assert fit.rms_error_m < 0.002


@pytest.mark.parametrize("index", range(len(KNOWN)))
def test_one_cameras_view_with_noise_fits_within_the_partial_targets(index: int) -> None:
    rng = np.random.default_rng(10 + index)
    mesh, pose = _placed(KNOWN[index], index)
    camera = pose[:3, 3] + np.array([0.35, -0.3, 0.25])
    points, normals = view_cloud(mesh, camera, 6000, rng, noise_m=0.001)
    assert len(points) < 0.7 * 6000  # what the camera does not see is missing
    fit = fit_superquadric(points, normals)
    axis, eps = _errors(KNOWN[index], fit.shape)
    assert axis < 0.10 and eps < 0.25, (fit.shape, axis, eps)


def test_a_fixed_seed_gives_the_same_fit() -> None:
    points, normals = surface_cloud(KNOWN[0].mesh, 5000, np.random.default_rng(3))
    first = fit_superquadric(points, normals, seed=7, max_points=800)
    again = fit_superquadric(points, normals, seed=7, max_points=800)
    assert first.shape == again.shape and np.array_equal(first.rotation, again.rotation)


@pytest.mark.parametrize(
    ("points", "message"),
    [
        (np.zeros((10, 3)), "too few"),
        (np.full((100, 3), np.nan), "not finite"),
        (np.linspace(0, 0.1, 300)[:, None] * np.ones((1, 3)), "on a line"),
        (np.zeros((100, 2)), "N×3"),
    ],
)
def test_what_cannot_be_fitted_is_refused_with_what_was_measured(points: np.ndarray, message: str) -> None:
    with pytest.raises(FitError, match=message):
        fit_superquadric(points)
