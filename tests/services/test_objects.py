"""The object library over HTTP: an upload checked at once (every bad file a 4xx naming what was measured),
imported by a real RQ worker on ``sim`` into a model and pictures; another tenant's object is a 404; deleting
keeps the content."""

import io

import numpy as np
import pytest
import trimesh
from dexfactory.datasets import layout
from dexfactory.jobs.queue import SIM_QUEUE
from dexfactory.objects.object_model import ObjectModel
from dexfactory.objects.shapes import box_with_hole, can
from dexfactory.settings import Settings
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from PIL import Image
from redis import Redis
from rq import SimpleWorker

from tests.services.conftest import auth


def _stl(mesh: trimesh.Trimesh, scale: float = 1.0) -> bytes:
    mesh = mesh.copy()
    mesh.apply_scale(scale)
    data: bytes = mesh.export(file_type="stl")
    return data


def _upload(client: TestClient, name: str, data: bytes, tenant: str = "alpha", **fields: str):
    return client.post("/objects", files={"file": (name, data)}, data=fields, headers=auth(tenant))


def test_an_upload_round_trip_mesh_record_model_pictures(
    worker_settings: Settings, client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    response = _upload(client, "block.stl", _stl(box_with_hole(), 1000.0), units="mm", density_kg_m3="800")
    assert response.status_code == 202, response.text
    created = response.json()
    object_id = created["object_id"]
    assert response.headers["Location"] == f"/objects/{object_id}"
    assert created["status"] == "queued" and created["kind"] == "mesh" and created["name"] == "block"
    assert created["properties"]["units"] == "mm" and "tenant" not in created and "source_key" not in created
    assert client.get(f"/objects/{object_id}/pictures", headers=auth()).status_code == 404  # not yet

    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)

    done = client.get(f"/objects/{object_id}", headers=auth()).json()
    assert done["status"] == "succeeded", done
    results = done["results"]
    assert results["extents_m"] == pytest.approx([0.10, 0.06, 0.05], abs=1e-6)
    assert results["mass_kg"] == pytest.approx(800.0 * box_with_hole().volume, rel=1e-4)
    assert results["watertight"] is True and results["collision"]["parts"] >= 2
    assert results["superquadric"]["rms_error_m"] < 0.01
    pictures = client.get(f"/objects/{object_id}/pictures", headers=auth())
    assert pictures.status_code == 200 and pictures.headers["content-type"] == "image/png"
    assert Image.open(io.BytesIO(pictures.content)).size == (768, 256)
    record = s3_store.get_json(f"objects/{object_id}/object.json")
    model = ObjectModel.from_npz(s3_store.get_bytes(record["model_key"]))
    assert len(model.parts) == results["collision"]["parts"]
    listed = client.get("/objects", headers=auth()).json()
    assert [o["object_id"] for o in listed["items"]] == [object_id]


def test_a_point_cloud_is_imported_as_its_superquadric(
    worker_settings: Settings, client: TestClient, redis_db: Redis
) -> None:
    buffer = io.BytesIO()
    np.save(buffer, can().sample(1500) * 100.0)
    response = _upload(client, "scan.npy", buffer.getvalue(), units="cm")
    assert response.status_code == 202, response.text
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)
    done = client.get(f"/objects/{response.json()['object_id']}", headers=auth()).json()
    assert done["status"] == "succeeded" and done["kind"] == "point_cloud" and done["results"]["collision"] is None
    axes = sorted(done["results"]["superquadric"]["shape"][a] for a in ("a1", "a2", "a3"))
    assert axes == pytest.approx([0.033, 0.033, 0.06], rel=0.1)


def _open_box() -> bytes:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.04)
    mesh.update_faces(mesh.vertices[mesh.faces].mean(axis=1)[:, 2] < 0.01)
    return _stl(mesh)


def _nan_obj() -> bytes:
    return b"v 0 0 0\nv 0.05 0 0\nv nan 0.05 0\nv 0 0 0.05\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def _sparse_cloud() -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, can().sample(12))
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("name", "data", "fields", "message"),
    [
        ("part.step", b"solid", {}, "unknown object file type 'step'"),
        ("part.glb", _stl(can())[:200], {}, "not a readable GLB"),
        ("part.stl", _stl(can())[:150], {}, "not a readable STL|holds no triangles"),
        ("part.obj", _nan_obj(), {}, "1 of 4 vertices are not finite"),
        ("can.stl", _stl(can(), 1000.0), {}, r"did you mean units=mm\?"),
        ("cup.stl", _open_box(), {}, "not a closed surface"),
        ("scan.npy", _sparse_cloud(), {}, "12 points, too few"),
        ("can.stl", _stl(can()), {"density_kg_m3": "500", "mass_kg": "0.2"}, "not both"),
        ("can.stl", _stl(can()), {"units": "inch"}, "Input should be 'm', 'cm' or 'mm'"),
        ("can.stl", _stl(can()), {"rgba": "1,0,0"}, "rgba"),
    ],
)
def test_bad_uploads_are_a_422_naming_what_was_measured(
    client: TestClient, s3_store: S3Store, name: str, data: bytes, fields: dict[str, str], message: str
) -> None:
    response = _upload(client, name, data, **fields)
    assert response.status_code == 422, response.text
    assert any(__import__("re").search(message, e["msg"]) for e in response.json()["detail"]), response.text
    assert list(s3_store.list("objects/")) == []  # no half object


def test_a_file_over_the_byte_limit_is_a_413(settings: Settings) -> None:
    from services.api.main import create_app

    small = settings.model_copy(update={"max_object_bytes": 2048})
    with TestClient(create_app(small)) as client:
        response = _upload(client, "can.stl", _stl(can()))
    assert response.status_code == 413 and "max_object_bytes" in response.json()["detail"]


def test_another_tenants_object_is_a_404_and_delete_keeps_the_content(
    worker_settings: Settings, client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    created = _upload(client, "can.stl", _stl(can())).json()
    object_id = created["object_id"]
    for method, path in [("get", ""), ("get", "/pictures"), ("delete", "")]:
        response = client.request(method, f"/objects/{object_id}{path}", headers=auth("beta"))
        assert response.status_code == 404, (method, path)
    assert client.get("/objects", headers=auth("beta")).json()["items"] == []
    assert client.delete(f"/objects/{object_id}", headers=auth()).status_code == 409  # still being imported
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)
    model_key = s3_store.get_json(f"objects/{object_id}/object.json")["model_key"]
    assert client.delete(f"/objects/{object_id}", headers=auth()).status_code == 204
    assert client.get(f"/objects/{object_id}", headers=auth()).status_code == 404
    assert s3_store.exists(model_key) and s3_store.exists(layout.object_source_key(created["content_sha256"], "stl"))


def test_the_sdk_uploads_waits_reads_the_pictures_and_deletes(
    worker_settings: Settings, client: TestClient, redis_db: Redis, tmp_path
) -> None:
    from dexfactory_sdk import Client, Object, ValidationError

    from tests.services.conftest import KEYS

    sdk = Client("http://testserver", KEYS["alpha"], http=client)
    path = tmp_path / "can.stl"
    path.write_bytes(_stl(can(), 100.0))
    uploaded = sdk.upload_object(path, units="cm", mass_kg=0.35, rgba=(0.2, 0.4, 0.9, 1.0))
    assert isinstance(uploaded, Object) and uploaded.status == "queued" and uploaded.properties.mass_kg == 0.35
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)
    done = uploaded.wait(timeout=30)
    assert done.status == "succeeded" and done.results is not None and done.results.mass_kg == pytest.approx(0.35)
    assert sdk.object_pictures(done.object_id).startswith(b"\x89PNG")
    assert [o.object_id for o in sdk.list_objects()] == [done.object_id]
    path.write_bytes(_stl(can(), 1000.0))  # millimetres, said to be centimetres
    with pytest.raises(ValidationError, match=r"did you mean units=mm\?"):
        sdk.upload_object(path, units="cm")
    sdk.delete_object(done.object_id)
    assert list(sdk.list_objects()) == []


def test_a_job_on_library_objects_grasps_them_and_its_episodes_name_them(
    worker_settings: Settings, client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    import pyarrow.parquet as pq

    from tests.services.conftest import job_body

    can_id = _upload(client, "can.stl", _stl(can())).json()["object_id"]
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)
    library = {"kind": "library", "objects": [{"id": can_id}], "scale": {"kind": "uniform", "low": 0.9, "high": 1.1}}
    body = job_body(num_trajectories=2, shard_size=2, policy="reference", object_distribution=library,
                    render={"enabled": False})  # fmt: skip
    # Another tenant cannot name it: the answer is that of an id nobody has.
    theirs = client.post("/jobs", json={**body, "dataset": {"id": "x"}}, headers=auth("beta"))
    assert theirs.status_code == 422 and f"no object {can_id!r}" in theirs.text
    response = client.post("/jobs", json=body, headers=auth())
    assert response.status_code == 202, response.text
    job = response.json()
    resolved = job["spec"]["object_distribution"]["objects"][0]
    sha = s3_store.get_json(f"objects/{can_id}/object.json")["content_sha256"]
    assert resolved["content_sha256"] == sha and len(resolved["model_id"]) == 16
    client.delete(f"/objects/{can_id}", headers=auth())  # the job still finds the content
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)
    done = client.get(f"/jobs/{job['job_id']}", headers=auth()).json()
    assert done["state"] == "succeeded", done
    key = layout.dataset_prefix(layout.tenant_dataset_id("alpha", "grasps")) + "meta/dexfactory/episodes-000.parquet"
    episodes = pq.read_table(io.BytesIO(s3_store.get_bytes(key))).to_pylist()
    assert len(episodes) == done["result"]["dataset_episodes"] >= 1
    for episode in episodes:
        shape = (
            episode["shape"] if "shape" in episode else {k[6:]: v for k, v in episode.items() if k.startswith("shape.")}
        )
        assert shape["object_id"] == can_id and shape["content_sha256"] == sha and 0.9 <= shape["scale"] <= 1.1


def test_p_phi_is_fitted_to_library_objects_and_generates_shapes_like_them(
    worker_settings: Settings, client: TestClient, redis_db: Redis
) -> None:
    from dexfactory.distributions import SuperquadricMixture

    ids = [_upload(client, name, _stl(make())).json()["object_id"] for name, make in
           (("can.stl", can), ("block.stl", box_with_hole))]  # fmt: skip
    early = client.post("/objects/fit-distribution", json={"objects": [{"id": ids[0]}]}, headers=auth())
    assert early.status_code == 422 and "is queued" in early.text  # not imported yet
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)
    body = {"objects": [{"id": ids[0], "weight": 3}, {"id": ids[1]}], "axis_spread": 0.05, "eps_spread": 0.05}
    response = client.post("/objects/fit-distribution", json=body, headers=auth())
    assert response.status_code == 200, response.text
    fit = response.json()
    assert [o["object_id"] for o in fit["objects"]] == ids
    mixture = SuperquadricMixture.model_validate(fit["object_distribution"])
    can_axes = sorted(fit["objects"][0]["superquadric"]["shape"][a] for a in ("a1", "a2", "a3"))
    assert can_axes == pytest.approx([0.033, 0.033, 0.06], rel=0.1)
    shapes = mixture.sample(np.random.default_rng(0), 400)
    near_can = [s for s in shapes if abs(sorted([s.a1, s.a2, s.a3])[2] - can_axes[2]) < 0.2 * can_axes[2]]
    assert 0.6 < len(near_can) / len(shapes) < 0.9  # weight 3 of 4
    # The mixture is a job's object_distribution as it is.
    job = client.post("/jobs", json={"num_trajectories": 2, "object_distribution": fit["object_distribution"],
                                     "render": {"enabled": False}}, headers=auth())  # fmt: skip
    assert job.status_code == 202, job.text
    theirs = client.post("/objects/fit-distribution", json={"objects": [{"id": ids[0]}]}, headers=auth("beta"))
    assert theirs.status_code == 422 and f"no object {ids[0]!r}" in theirs.text


def test_a_training_on_library_objects_is_resolved_to_their_content(
    worker_settings: Settings, client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    can_id = _upload(client, "can.stl", _stl(can())).json()["object_id"]
    library = {"kind": "library", "objects": [{"id": can_id}]}
    queued = client.post("/policies", json={"object_distribution": library}, headers=auth())
    assert queued.status_code == 422 and "is queued" in queued.text
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)
    response = client.post("/policies", json={"object_distribution": library}, headers=auth())
    assert response.status_code == 202, response.text
    ref = response.json()["spec"]["object_distribution"]["objects"][0]
    assert ref["content_sha256"] == s3_store.get_json(f"objects/{can_id}/object.json")["content_sha256"]
    theirs = client.post("/policies", json={"object_distribution": library}, headers=auth("beta"))
    assert theirs.status_code == 422 and f"no object {can_id!r}" in theirs.text


def test_an_evaluation_grasps_a_library_object(
    worker_settings: Settings, client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    from dexfactory.jobs.queue import BC_QUEUE

    can_id = _upload(client, "can.stl", _stl(can())).json()["object_id"]
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)
    obj = {"name": "can", "group": "OOD", "library_object": {"id": can_id, "pose": "standing"}, "rgb": [0.8, 0.1, 0.1]}
    body = {"policy": {"kind": "reference"}, "objects": [obj], "trials_per_object": 2, "domain": "generation"}
    both = {**obj, "shape": {"a1": 0.03, "a2": 0.03, "a3": 0.05, "eps1": 1.0, "eps2": 1.0}}
    refused = client.post("/evaluations", json={**body, "objects": [both]}, headers=auth())
    assert refused.status_code == 422 and "not both" in refused.text
    theirs = client.post("/evaluations", json=body, headers=auth("beta"))
    assert theirs.status_code == 422 and f"no object {can_id!r}" in theirs.text
    response = client.post("/evaluations", json=body, headers=auth())
    assert response.status_code == 202, response.text
    evaluation = response.json()
    assert evaluation["spec"]["objects"][0]["library_object"]["content_sha256"] is not None
    SimpleWorker([BC_QUEUE], connection=redis_db).work(burst=True)
    done = client.get(f"/evaluations/{evaluation['evaluation_id']}", headers=auth()).json()
    assert done["status"] == "succeeded", done
    [result] = done["results"]["objects"]
    assert result["name"] == "can" and result["trials"] == 2 and result["successes"] == 2  # a standing can


def test_a_library_jobs_episodes_are_the_same_whatever_its_sharding(
    worker_settings: Settings, client: TestClient, s3_store: S3Store, redis_db: Redis
) -> None:
    """Each slot's draws (object, scale, pose, seeds) are its own: shards of 1 or of 3, run in any order by any
    worker, give the same episodes."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tests.services.conftest import job_body

    ids = [
        _upload(client, f"{n}.stl", _stl(make())).json()["object_id"]
        for n, make in (("can", can), ("block", box_with_hole))
    ]
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)
    library = {
        "kind": "library",
        "objects": [{"id": i} for i in ids],
        "scale": {"kind": "uniform", "low": 0.9, "high": 1.1},
    }
    for dataset, shard_size in (("one", 1), ("three", 3)):
        body = job_body(
            num_trajectories=3, shard_size=shard_size, policy="reference", seed=7, max_attempts_per_trajectory=2,
            object_distribution=library, dataset={"id": dataset}, render={"enabled": False},
        )  # fmt: skip
        assert client.post("/jobs", json=body, headers=auth()).status_code == 202
    SimpleWorker([SIM_QUEUE], connection=redis_db).work(burst=True)

    def table(dataset: str, folder: str) -> pa.Table:
        prefix = layout.dataset_prefix(layout.tenant_dataset_id("alpha", dataset))
        keys = sorted(k for k in s3_store.list(prefix + folder) if k.endswith(".parquet"))
        return pa.concat_tables([pq.read_table(io.BytesIO(s3_store.get_bytes(k))) for k in keys])

    assert table("one", "data/").equals(table("three", "data/"))
    meta = {d: table(d, "meta/dexfactory/episodes").drop_columns(["job_id", "shard_index"]) for d in ("one", "three")}
    assert meta["one"].equals(meta["three"])
    assert set(meta["one"].column("shape.object_id").to_pylist()) <= set(ids)


def test_an_object_is_added_from_a_file_in_a_store(
    settings: Settings, s3_store: S3Store, redis_db: Redis, tmp_path
) -> None:
    from services.api.main import create_app

    root = tmp_path / "imports"
    (root / "scans").mkdir(parents=True)
    (root / "scans" / "can.stl").write_bytes(_stl(can(), 1000.0))
    incoming = S3Store(s3_store.settings.model_copy(update={"prefix": "incoming"}))  # beside the factory's prefix
    incoming.put_bytes("cad/block.stl", _stl(box_with_hole()))
    with TestClient(create_app(settings.model_copy(update={"import_root": str(root)}))) as client:

        def post(source: str, **body: object):
            return client.post("/objects/import", json={"source": source, **body}, headers=auth())

        local = post("local:scans/can.stl", properties={"units": "mm"})
        assert local.status_code == 202, local.text
        assert local.json()["name"] == "can" and local.json()["properties"]["units"] == "mm"
        bucket = s3_store.settings.bucket
        remote = post(f"s3://{bucket}/incoming/cad/block.stl", name="block")
        assert remote.status_code == 202, remote.text
        assert remote.json()["content_sha256"] == __import__("hashlib").sha256(_stl(box_with_hole())).hexdigest()
        # What is refused, and why.
        assert "did you mean units=mm?" in post("local:scans/can.stl").text  # the file's own checks
        assert "leaves the import root" in post("local:../secret.stl").text
        assert "no such file" in post("local:scans/missing.stl").text
        own = post(f"s3://{bucket}/{s3_store.settings.prefix}/object-content/x/source.stl")
        assert own.status_code == 422 and "factory's own store" in own.text
        assert post("ftp://x/y.stl").status_code == 422
        for odd in ("s3:///:", "s3:///0", "s3://bucket-only", f"s3://{bucket}/a/:", "local:scans/"):  # the fuzzer's
            assert post(odd).status_code == 422, odd
