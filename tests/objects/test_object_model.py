"""A file's mesh becomes a simulation model: repaired where safe, decomposed into convex parts, weighed, posed,
fitted and pictured."""

import numpy as np
import pytest
import trimesh
from dexfactory.objects.object_file import ObjectFile, ObjectFileError
from dexfactory.objects.object_model import DEFAULT_DENSITY_KG_M3, ObjectModel, build_object_model
from dexfactory.objects.pictures import PANEL_PX, object_panels
from dexfactory.objects.repair import MeshRepairError, repair_mesh
from dexfactory.objects.shapes import SHAPES, banana, box_with_hole


def test_the_realistic_shapes_are_closed_solids_of_real_size() -> None:
    for name, make in SHAPES.items():
        mesh = make()
        assert mesh.is_watertight and mesh.is_volume, name
        assert 0.04 < max(mesh.extents) < 0.25 and mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-9), name


def test_a_small_hole_is_closed_and_said() -> None:
    mesh = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    mesh.update_faces(np.arange(len(mesh.faces)) != 0)  # one triangle missing
    repaired, repair = repair_mesh(mesh, "box")
    assert not repair.watertight_before and repaired.is_watertight
    assert repaired.volume == pytest.approx(0.05**3, rel=1e-6)
    assert any("closed holes" in action for action in repair.actions)


def test_duplicate_vertices_are_merged_and_said() -> None:
    box = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    soup = trimesh.Trimesh(box.triangles.reshape(-1, 3), np.arange(36).reshape(-1, 3), process=False)
    repaired, repair = repair_mesh(soup, "soup")
    assert repaired.is_watertight and len(repaired.vertices) == 8
    assert repair.actions[0] == "merged 28 duplicate vertices"


def test_a_mesh_open_beyond_safe_repair_is_refused_with_why() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.04)
    mesh.update_faces(mesh.vertices[mesh.faces].mean(axis=1)[:, 2] < 0.01)  # the top half is gone
    with pytest.raises(MeshRepairError, match=r"not a closed surface: \d+ edges still bound holes"):
        repair_mesh(mesh, "cup")


def test_a_flat_mesh_is_refused_for_its_zero_volume() -> None:
    square = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]], [[0, 1, 2], [0, 2, 3]])
    pillow = trimesh.util.concatenate([square, trimesh.Trimesh(square.vertices, square.faces[:, ::-1])])
    with pytest.raises(MeshRepairError):
        repair_mesh(pillow, "sheet")


def test_a_concave_object_gets_convex_parts_a_mass_rest_poses_and_a_fit() -> None:
    built = build_object_model(ObjectFile("stl", mesh=box_with_hole()), "block", density_kg_m3=800.0)
    model = built.model
    assert built.collision is not None and 2 <= len(model.parts) <= built.collision.settings.max_parts
    assert all(part.is_convex for part in model.parts)
    assert all(len(p.vertices) <= built.collision.settings.max_hull_vertices for p in model.parts)
    assert model.mass_kg == pytest.approx(800.0 * box_with_hole().volume, rel=1e-6)
    np.testing.assert_allclose(model.mesh.center_mass, 0.0, atol=1e-9)  # the frame's origin
    assert model.rest_probabilities.sum() == pytest.approx(1.0) and len(model.rest_poses) >= 2
    # The block is 10 × 6 × 5 cm: its fitted superquadric is a box of about those semi-axes.
    assert sorted([model.fit.shape.a1, model.fit.shape.a2, model.fit.shape.a3]) == pytest.approx(
        [0.025, 0.03, 0.05], rel=0.15
    )


def test_a_given_mass_sets_the_density() -> None:
    model = build_object_model(ObjectFile("obj", mesh=banana()), "banana", mass_kg=0.12).model
    assert model.mass_kg == pytest.approx(0.12)
    default = build_object_model(ObjectFile("obj", mesh=banana()), "banana").model
    assert default.mass_kg == pytest.approx(DEFAULT_DENSITY_KG_M3 * banana().volume, rel=1e-6)
    with pytest.raises(ObjectFileError, match="density or its mass, not both"):
        build_object_model(ObjectFile("obj", mesh=banana()), "banana", mass_kg=0.1, density_kg_m3=500.0)


def test_a_point_cloud_is_simulated_as_its_fitted_superquadric() -> None:
    points = banana().sample(2000)
    model = build_object_model(ObjectFile("npy", points=points), "scan").model
    assert len(model.parts) == 1 and model.mesh.is_watertight
    assert model.mesh.volume == pytest.approx(model.fit.shape.volume_m3)


def test_a_cloud_too_sparse_to_fit_is_refused() -> None:
    with pytest.raises(ObjectFileError, match="'scan': 20 points are too few"):
        build_object_model(ObjectFile("npy", points=banana().sample(20)), "scan")


def test_the_stored_model_reads_back_exactly() -> None:
    model = build_object_model(ObjectFile("stl", mesh=box_with_hole()), "block").model
    again = ObjectModel.from_npz(model.to_npz())
    assert np.array_equal(again.mesh.vertices, model.mesh.vertices) and len(again.parts) == len(model.parts)
    assert all(np.array_equal(a.vertices, b.vertices) for a, b in zip(again.parts, model.parts, strict=True))
    assert again.fit.shape == model.fit.shape and again.mass_kg == model.mass_kg
    np.testing.assert_array_equal(again.rest_poses, model.rest_poses)
    assert again.stated_density_kg_m3 is None and again.friction == 1.0
    stated = build_object_model(ObjectFile("stl", mesh=box_with_hole()), "block", mass_kg=0.2, friction=0.5).model
    again = ObjectModel.from_npz(stated.to_npz())
    assert again.stated_density_kg_m3 == pytest.approx(0.2 / box_with_hole().volume) and again.friction == 0.5


def test_the_pictures_show_mesh_parts_and_superquadric_side_by_side() -> None:
    model = build_object_model(ObjectFile("stl", mesh=box_with_hole()), "block").model
    image = object_panels(model)
    assert image.shape == (PANEL_PX, 3 * PANEL_PX, 3)
    panels = np.split(image[20:], 3, axis=1)  # below the titles
    covered = [float((panel.max(axis=2) > 40).mean()) for panel in panels]
    assert all(0.03 < c < 0.8 for c in covered), covered
    # The parts are coloured each their own: the middle panel has more distinct hues than the mesh's.
    hues = [len(np.unique((p[p.max(axis=2) > 40] // 64).reshape(-1, 3), axis=0)) for p in panels[:2]]
    assert hues[1] > hues[0]
