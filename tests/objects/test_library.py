"""Library objects in runs: drawn by weight and scale, read by content from the store, and carried into the
processes of a vectorised environment (a preloaded library pickles)."""

import pickle

import numpy as np
import pytest
from dexfactory.datasets import layout
from dexfactory.distributions import LibraryObjects, ObjectDistribution
from dexfactory.geometry.mesh_object import MeshObject
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.objects.library import ObjectLibrary, draw_objects
from dexfactory.objects.object_file import ObjectFile
from dexfactory.objects.object_model import build_object_model
from dexfactory.objects.shapes import box_with_hole, can
from dexfactory.storage import LocalStore

CAN, BLOCK = "obj-000000000001-00000001", "obj-000000000002-00000002"


@pytest.fixture(scope="module")
def library_spec(tmp_path_factory: pytest.TempPathFactory) -> tuple[LocalStore, LibraryObjects]:
    store = LocalStore(tmp_path_factory.mktemp("store"))
    refs = []
    for object_id, make, sha in ((CAN, can, "a" * 64), (BLOCK, box_with_hole, "b" * 64)):
        model = build_object_model(ObjectFile("stl", mesh=make()), object_id).model
        store.put_bytes(layout.object_model_key(sha, "0" * 16), model.to_npz())
        refs.append(
            {"id": object_id, "content_sha256": sha, "model_id": "0" * 16, "weight": 3.0 if make is can else 1.0}
        )
    spec = LibraryObjects.model_validate(
        {"kind": "library", "objects": refs, "scale": {"kind": "uniform", "low": 0.8, "high": 1.2}, "pose": "standing"}
    )
    return store, spec


def test_objects_are_drawn_by_weight_and_scale_from_their_content(library_spec) -> None:
    store, spec = library_spec
    drawn = draw_objects(spec, np.random.default_rng(0), 200, ObjectLibrary(store))
    assert all(isinstance(o, MeshObject) and o.standing and 0.8 <= o.scale <= 1.2 for o in drawn)
    share = sum(o.object_id == CAN for o in drawn) / len(drawn)
    assert 0.65 < share < 0.85  # weight 3 of 4
    again = draw_objects(spec, np.random.default_rng(0), 200, ObjectLibrary(store))
    assert [o.key for o in again] == [o.key for o in drawn]  # a fixed seed draws the same objects


def test_superquadrics_are_drawn_as_before() -> None:
    dist = ObjectDistribution()
    assert draw_objects(dist, np.random.default_rng(5), 3, None) == dist.sample(np.random.default_rng(5), 3)
    assert all(isinstance(s, ShapeParams) for s in draw_objects(dist, np.random.default_rng(5), 3, None))


def test_a_preloaded_library_pickles_and_needs_no_store(library_spec) -> None:
    store, spec = library_spec
    carried = pickle.loads(pickle.dumps(ObjectLibrary(store).preloaded(spec)))
    assert carried.store is None
    drawn = draw_objects(spec, np.random.default_rng(1), 5, carried)
    assert {o.object_id for o in drawn} <= {CAN, BLOCK}
    with pytest.raises(ValueError, match="needs the object library"):
        draw_objects(spec, np.random.default_rng(1), 1, None)
