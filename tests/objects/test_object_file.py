"""Reading object files: every format in its units, and every bad file refused with what was measured."""

import io

import numpy as np
import pytest
import trimesh
from dexfactory.objects import object_file
from dexfactory.objects.object_file import ObjectFileError, ObjectTooLargeError, Units, read_object_file
from dexfactory.objects.shapes import box_with_hole, can


def _export(mesh: trimesh.Trimesh, fmt: str) -> bytes:
    data = mesh.export(file_type=fmt)
    return data.encode() if isinstance(data, str) else data


@pytest.mark.parametrize("fmt", ["obj", "stl", "ply", "glb", "off"])
def test_each_mesh_format_reads_back_the_same_solid(fmt: str) -> None:
    mesh = box_with_hole()
    read = read_object_file(_export(mesh, fmt), f"part.{fmt}")
    assert read.kind == "mesh" and read.format == fmt
    read.mesh.merge_vertices()
    assert read.mesh.volume == pytest.approx(mesh.volume, rel=1e-4)
    np.testing.assert_allclose(read.extents_m, mesh.extents, atol=1e-6)


def test_units_scale_the_file_to_metres() -> None:
    millimetres = can().copy()
    millimetres.apply_scale(1000.0)
    read = read_object_file(_export(millimetres, "stl"), "can.stl", Units.mm)
    np.testing.assert_allclose(read.extents_m, can().extents, rtol=1e-6)


def test_a_file_in_millimetres_read_as_metres_is_refused_with_the_likely_unit() -> None:
    millimetres = can().copy()
    millimetres.apply_scale(1000.0)
    with pytest.raises(ObjectFileError, match=r"66 × 66 × 120 m .*did you mean units=mm\?"):
        read_object_file(_export(millimetres, "stl"), "can.stl", "m")


def test_a_file_colour_is_kept() -> None:
    mesh = can()
    mesh.visual.face_colors = [20, 200, 40, 255]
    read = read_object_file(_export(mesh, "ply"), "can.ply")
    assert read.colour_rgba is not None and read.colour_rgba[1] == pytest.approx(200 / 255, abs=0.01)


def test_point_clouds_from_arrays_with_and_without_normals() -> None:
    points = can().sample(500)
    normals = np.tile([0.0, 0.0, 2.0], (500, 1))
    buffer = io.BytesIO()
    np.save(buffer, np.hstack([points, normals]))
    read = read_object_file(buffer.getvalue(), "scan.npy", "m")
    assert read.kind == "point_cloud" and read.points.shape == (500, 3)
    np.testing.assert_allclose(read.normals, np.tile([0.0, 0.0, 1.0], (500, 1)))  # made unit length
    buffer = io.BytesIO()
    np.savez(buffer, points=points * 100.0)
    read = read_object_file(buffer.getvalue(), "scan.npz", "cm")
    np.testing.assert_allclose(read.points, points)
    assert read.normals is None


def test_a_ply_without_faces_is_a_point_cloud() -> None:
    data = trimesh.PointCloud(can().sample(300)).export(file_type="ply")
    read = read_object_file(data, "cloud.ply")
    assert read.kind == "point_cloud" and len(read.points) == 300


def _obj_with_nan() -> bytes:
    return b"v 0 0 0\nv 0.05 0 0\nv nan 0.05 0\nv 0 0 0.05\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def _npz_without_points() -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, xyz=np.zeros((10, 3)))
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("data", "name", "message"),
    [
        (b"solid x\n", "part.step", "unknown object file type 'step'"),
        (b"", "part.stl", "is empty"),
        (_export(box_with_hole(), "glb")[:300], "part.glb", "not a readable GLB"),
        (b"this is not a mesh at all\n" * 4, "part.glb", "not a readable GLB"),
        (_obj_with_nan(), "part.obj", "1 of 4 vertices are not finite"),
        (b"v 0 0 0\nv 1 0 0\n", "part.obj", "holds no triangles|not a readable"),
        (b"\x93NUMPY garbage", "scan.npy", "not a readable npy"),
        (_npz_without_points(), "scan.npz", r"needs a 'points' array .* has \['xyz'\]"),
    ],
)
def test_bad_files_are_refused_with_what_was_wrong(data: bytes, name: str, message: str) -> None:
    with pytest.raises(ObjectFileError, match=message):
        read_object_file(data, name)


def test_a_point_array_of_the_wrong_shape_is_refused() -> None:
    buffer = io.BytesIO()
    np.save(buffer, np.zeros((10, 4)))
    with pytest.raises(ObjectFileError, match=r"N×3 .* got shape \(10, 4\)"):
        read_object_file(buffer.getvalue(), "scan.npy")


def test_too_many_faces_is_its_own_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(object_file, "MAX_FACES", 100)
    with pytest.raises(ObjectTooLargeError, match="144 faces, more than the 100"):
        read_object_file(_export(box_with_hole(), "stl"), "part.stl")
