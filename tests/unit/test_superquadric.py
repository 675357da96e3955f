import math

import numpy as np
import pytest
from dexfactory.geometry.superquadric import ShapeParams, ShapeParamsError


@pytest.mark.parametrize("eps", [(0.1, 0.1), (0.5, 1.5), (1.0, 1.0), (2.0, 2.0), (1.7, 0.3)])
def test_mesh_vertices_lie_on_the_implicit_surface(eps: tuple[float, float]) -> None:
    shape = ShapeParams(0.03, 0.045, 0.08, *eps)
    f = shape.implicit(shape.mesh.vertices)
    assert np.max(np.abs(f)) < 1e-9
    assert shape.mesh.is_watertight and shape.mesh.is_winding_consistent
    assert shape.mesh.volume > 0  # outward-facing triangles


def test_ellipsoid_volume_matches_the_closed_form() -> None:
    a = (0.03, 0.04, 0.08)
    shape = ShapeParams(*a, 1.0, 1.0)
    exact = 4.0 / 3.0 * math.pi * a[0] * a[1] * a[2]
    assert shape.volume_analytic_m3 == pytest.approx(exact, rel=1e-12)
    assert shape.volume_m3 == pytest.approx(exact, rel=0.015)  # the mesh is inscribed: slightly smaller
    assert shape.volume_m3 < exact


@pytest.mark.parametrize("eps", [(0.2, 0.2), (0.6, 1.8), (2.0, 2.0)])
def test_mesh_volume_tracks_the_analytic_volume(eps: tuple[float, float]) -> None:
    shape = ShapeParams(0.025, 0.05, 0.07, *eps)
    assert shape.volume_m3 == pytest.approx(shape.volume_analytic_m3, rel=0.02)


def test_box_limit_and_inertia() -> None:
    box = ShapeParams(0.02, 0.03, 0.05, 0.1, 0.1)
    assert box.volume_analytic_m3 == pytest.approx(8 * 0.02 * 0.03 * 0.05, rel=0.03)
    mass, inertia = box.inertia(density_kg_m3=1000.0)
    assert mass == pytest.approx(1000.0 * box.volume_m3)
    # The longest axis (z) has the smallest moment.
    assert inertia[2, 2] < inertia[1, 1] < inertia[0, 0]


def test_normals_are_unit_and_point_outward() -> None:
    shape = ShapeParams(0.03, 0.04, 0.06, 0.7, 1.4)
    points, normals = shape.sample_surface(200, np.random.default_rng(0))
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert np.all(shape.implicit(points + 1e-3 * normals) > 0)
    assert np.all(shape.implicit(points - 1e-3 * normals) < 0)


def test_ray_meets_the_surface() -> None:
    shape = ShapeParams(0.03, 0.04, 0.06, 1.0, 1.0)
    hit = shape.ray_surface(np.array([0.5, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]))
    np.testing.assert_allclose(hit, [0.03, 0.0, 0.0], atol=1e-6)
    with pytest.raises(ValueError, match="does not enter"):
        shape.ray_surface(np.array([0.5, 0.5, 0.0]), np.array([0.0, 1.0, 0.0]))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"a1": 0.0}, r"a1 must be a finite semi-axis length in metres > 0.005"),
        ({"a2": 0.0001}, r"a2 must be a finite semi-axis length in metres > 0.005 \(5 mm\)"),
        ({"a2": -0.01}, r"a2 must be a finite"),
        ({"a3": float("nan")}, r"a3 must be a finite"),
        ({"a1": 3.0}, r"larger than 1 m; semi-axes are in metres"),
        ({"eps1": 0.0}, r"eps1 must be in \(0, 2\]"),
        ({"eps2": 2.5}, r"eps2 must be in \(0, 2\]"),
        ({"eps2": float("inf")}, r"eps2 must be in \(0, 2\]"),
    ],
)
def test_invalid_shape_params_raise_clear_errors(kwargs: dict[str, float], message: str) -> None:
    values = {"a1": 0.03, "a2": 0.03, "a3": 0.06, "eps1": 1.0, "eps2": 1.0, **kwargs}
    with pytest.raises(ShapeParamsError, match=message):
        ShapeParams(**values)
