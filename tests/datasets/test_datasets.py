"""Generation jobs end to end in-process: LeRobot v3.0 invariants, determinism, crash safety, appends."""

import hashlib
import json
from pathlib import Path
from typing import Any

import dexfactory.datasets as datasets
import duckdb
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dexfactory.config import RenderConfig, SceneConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec
from dexfactory.datasets.spec import DEFAULT_TASK
from dexfactory.datasets.video import frame_count
from dexfactory.generation.embedded import run_job
from dexfactory.generation.finalize import FinalizeError, finalize_job
from dexfactory.generation.shard import run_shard
from dexfactory.storage import LocalStore, ObjectStore

from tests.conftest import S3Server

SMALL = RenderConfig(width=64, height=64)


def spec(n: int = 4, shard_size: int = 2, dataset: str = "ds", **kw: Any) -> GenerationSpec:
    return GenerationSpec(
        num_trajectories=n,
        shard_size=shard_size,
        render=SMALL,
        seed=kw.pop("seed", 7),
        policy=kw.pop("policy", "reference"),  # these tests are about the files, not the shipped policy
        dataset=DatasetTarget(id=dataset, append=kw.pop("append", False)),
        **kw,
    )


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> tuple[LocalStore, GenerationSpec, dict[str, Any]]:
    store = LocalStore(tmp_path_factory.mktemp("store"))
    s = spec()
    return store, s, run_job(s, store).manifest


def test_lerobot_v3_layout_invariants(generated: tuple[LocalStore, GenerationSpec, dict[str, Any]]) -> None:
    store, _, manifest = generated
    root = store.root / "datasets" / "ds"
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10 and info["total_episodes"] == 4
    assert info["splits"] == {"train": "0:4"} and info["total_tasks"] == 1
    assert info["features"]["observation.images.left"]["shape"] == [64, 64, 3]
    assert info["features"]["action"]["shape"] == [24] and info["features"]["observation.state"]["dtype"] == "float32"
    state_names = info["features"]["observation.state"]["names"]
    assert len(state_names) == 34 and state_names[:3] == ["wrist_x", "wrist_y", "wrist_z"]
    assert state_names[-5:] == ["torque_FFJ3", "torque_MFJ3", "torque_RFJ3", "torque_LFJ3", "torque_THJ2"]
    assert info["features"]["action"]["names"][6:8] == ["THJ5", "THJ4"]

    frames = pd.concat([pd.read_parquet(p) for p in sorted((root / "data").glob("*/*.parquet"))])
    assert len(frames) == info["total_frames"] == manifest["counts"]["frames"]
    assert frames["index"].tolist() == list(range(len(frames)))  # contiguous global indices
    assert sorted(frames["episode_index"].unique().tolist()) == [0, 1, 2, 3]
    np.testing.assert_allclose(frames["timestamp"], frames["frame_index"] / info["fps"], atol=1e-6)
    schema = pq.read_schema(next((root / "data").glob("*/*.parquet")))
    state_type = schema.field("observation.state").type
    assert pa.types.is_fixed_size_list(state_type) and state_type.list_size == 34
    assert state_type.value_type == pa.float32()

    episodes = pd.read_parquet(root / "meta/episodes/chunk-000/file-000.parquet")
    assert episodes["episode_index"].tolist() == [0, 1, 2, 3]
    for _, ep in episodes.iterrows():
        rows = frames[frames["episode_index"] == ep["episode_index"]]
        assert len(rows) == ep["length"] == ep["dataset_to_index"] - ep["dataset_from_index"]
        assert rows["index"].iloc[0] == ep["dataset_from_index"]
        assert rows["frame_index"].tolist() == list(range(ep["length"]))
        span = ep["videos/observation.images.left/to_timestamp"] - ep["videos/observation.images.left/from_timestamp"]
        assert span == pytest.approx(ep["length"] / info["fps"])
    # Every video file holds exactly the frames of the episodes it serves.
    for (chunk, fi), group in episodes.groupby(
        ["videos/observation.images.left/chunk_index", "videos/observation.images.left/file_index"]
    ):
        path = root / f"videos/observation.images.left/chunk-{chunk:03d}/file-{fi:03d}.mp4"
        assert frame_count(path) == group["length"].sum()

    tasks = pd.read_parquet(root / "meta/tasks.parquet")
    assert tasks.index.name == "task" and tasks["task_index"].tolist() == [0]
    stats = json.loads((root / "meta/stats.json").read_text())
    assert len(stats["action"]["mean"]) == 24 and stats["action"]["count"] == [len(frames)]
    assert np.asarray(stats["observation.images.left"]["mean"]).shape == (3, 1, 1)
    assert {"q01", "q50", "q99"} <= set(stats["observation.state"])

    for key, meta in manifest["files"].items():  # the manifest names every file with its hash
        assert hashlib.sha256((root / key).read_bytes()).hexdigest() == meta["sha256"], key
    assert manifest["counts"]["accepted"] == 4 and 0 < manifest["yield"] <= 1


def test_reader_and_torch_dataset(generated: tuple[LocalStore, GenerationSpec, dict[str, Any]]) -> None:
    store, _, manifest = generated
    ds = datasets.open(store.root / "datasets" / "ds")
    assert ds.num_episodes == 4
    eps = ds.episodes
    assert eps["verdict.success"].all() and (eps["verdict.lift_height_m"] >= 0.05).all()
    assert {"shape.eps1", "skill.elevation_deg", "randomization.object_rgba", "seed", "policy"} <= set(eps.columns)
    frames = ds.episode_frames(2)
    assert frames.shape == (eps["length"][2], 64, 64, 3) and frames.std() > 5
    bc = ds.torch()
    assert len(bc) == manifest["counts"]["frames"]
    item = bc[int(eps["dataset_from_index"][2]) + 5]
    assert item["episode_index"] == 2 and item["frame_index"] == 5
    assert tuple(item["observation.images.left"].shape) == (3, 64, 64)
    assert float(item["observation.images.left"].max()) <= 1.0
    np.testing.assert_allclose(item["observation.images.left"].permute(1, 2, 0).numpy() * 255, frames[5], atol=1)
    assert tuple(item["action"].shape) == (24,)
    # The files open directly in DuckDB and pyarrow, no dexfactory needed.
    root = store.root / "datasets" / "ds"
    counts = duckdb.sql(f"SELECT count(*), count(DISTINCT episode_index) FROM '{root}/data/*/*.parquet'").fetchall()[0]
    assert counts == (manifest["counts"]["frames"], 4)
    assert pq.ParquetDataset(root / "data").read(columns=["action"]).num_rows == manifest["counts"]["frames"]
    with pytest.raises(datasets.DatasetError, match=r"no manifest\.json"):
        datasets.open(store.root / "jobs")


def test_one_and_two_shards_give_the_same_episodes(tmp_path: Path) -> None:
    one = LocalStore(tmp_path / "one")
    two = LocalStore(tmp_path / "two")
    run_job(spec(n=2, shard_size=2), one)
    run_job(spec(n=2, shard_size=1), two)
    a, b = datasets.open(one.root / "datasets/ds"), datasets.open(two.root / "datasets/ds")
    for feature in ("observation.state", "action", "observation.contacts", "observation.privileged"):
        np.testing.assert_array_equal(a.arrays(feature), b.arrays(feature), err_msg=feature)
    cols = ["shape.a1", "shape.eps1", "skill.elevation_deg", "seed", "verdict.lift_height_m", "slot", "attempt"]
    pd.testing.assert_frame_equal(a.episodes[cols], b.episodes[cols])
    for k in range(2):  # videos are encoded per shard: same frames up to lossy compression
        diff = np.abs(a.episode_frames(k).astype(int) - b.episode_frames(k).astype(int))
        assert diff.mean() < 2.0


def test_rerunning_a_shard_gives_identical_bytes(tmp_path: Path) -> None:
    s = spec(n=1, shard_size=1)
    stores = [LocalStore(tmp_path / "a"), LocalStore(tmp_path / "b")]
    for st in stores:
        run_shard(s, "job-x", 0, st)
    keys = list(stores[0].list())
    assert keys == list(stores[1].list()) and len(keys) == 3
    for key in keys:
        assert stores[0].get_bytes(key) == stores[1].get_bytes(key), key


class CrashingStore(LocalStore):
    """Dies (like a killed worker) when asked to write its n-th object."""

    def __init__(self, root: Path, crash_on_put: int) -> None:
        super().__init__(root)
        self.puts, self.crash_on_put = 0, crash_on_put

    def put_bytes(self, key: str, data: bytes, content_type: str = "application/octet-stream") -> None:
        self.puts += 1
        if self.puts == self.crash_on_put:
            raise KeyboardInterrupt("worker killed")
        super().put_bytes(key, data, content_type)


def test_a_shard_killed_mid_write_leaves_nothing_visible(tmp_path: Path) -> None:
    s = spec(n=2, shard_size=2)
    crashing = CrashingStore(tmp_path / "store", crash_on_put=2)  # after data.parquet, before the video
    with pytest.raises(KeyboardInterrupt):
        run_shard(s, "job-k", 0, crashing)
    store = LocalStore(tmp_path / "store")
    assert not store.exists("jobs/job-k/shards/00000/shard.json")  # not recorded: it will run again
    with pytest.raises(FinalizeError, match="shard 0 has not finished"):
        finalize_job(s, "job-k", store)
    assert list(store.list("datasets/")) == []  # no dataset is visible
    record = run_shard(s, "job-k", 0, store)
    assert record["accepted"] == 2
    again = run_shard(s, "job-k", 0, store)  # recorded shards are never run twice
    assert again == record
    manifest = finalize_job(s, "job-k", store)
    assert manifest["counts"]["episodes"] == 2
    assert finalize_job(s, "job-k", store) == manifest  # idempotent


def test_append_adds_episodes_without_rewriting(tmp_path: Path) -> None:
    store = LocalStore(tmp_path / "s")
    first = run_job(spec(n=2, shard_size=2, dataset="grow"), store).manifest
    before = {k: store.get_bytes(f"datasets/grow/{k}") for k in first["files"] if k.startswith(("data/", "videos/"))}
    with pytest.raises(FinalizeError, match=r"already exists; set dataset\.append=true"):
        run_job(spec(n=1, shard_size=1, dataset="grow").model_copy(update={"seed": 8}), store)
    other_task = "Pick up the object."
    second = run_job(spec(n=1, shard_size=1, dataset="grow", append=True, seed=8, task=other_task), store).manifest
    assert second["counts"]["episodes"] == 3 and len(second["jobs"]) == 2
    for key, data in before.items():
        assert store.get_bytes(f"datasets/grow/{key}") == data
    ds = datasets.open(store.root / "datasets/grow")
    assert ds.episodes["episode_index"].tolist() == [0, 1, 2]
    assert ds.episodes["job_id"].nunique() == 2
    tasks = pd.read_parquet(store.root / "datasets/grow/meta/tasks.parquet")
    assert tasks.index.tolist() == [DEFAULT_TASK, other_task] and tasks["task_index"].tolist() == [0, 1]
    frames = ds.frames()
    assert set(frames[frames["episode_index"] < 2]["task_index"]) == {0}
    assert set(frames[frames["episode_index"] == 2]["task_index"]) == {1}
    assert (
        len(ds.arrays("action"))
        == json.loads((store.root / "datasets/grow/meta/stats.json").read_text())["timestamp"]["count"][0]
    )  # stats cover the whole dataset, old episodes included
    bigger = spec(n=1, shard_size=1, dataset="grow", append=True, seed=9).model_copy(
        update={"render": RenderConfig(width=96, height=96)}
    )
    with pytest.raises(FinalizeError, match=r"differ in .*image_size"):
        run_job(bigger, store)


def test_an_interrupted_append_is_not_read_as_the_dataset(tmp_path: Path) -> None:
    store = LocalStore(tmp_path)
    run_job(spec(n=1, shard_size=1, dataset="half"), store)
    info = store.get_json("datasets/half/meta/info.json")
    store.put_json("datasets/half/meta/info.json", {**info, "total_episodes": 2})  # what a crashed append leaves
    with pytest.raises(datasets.DatasetError, match="append to this dataset is in progress or was interrupted"):
        datasets.open(store.root / "datasets/half")


def test_rejected_episodes_are_kept_apart_when_asked(tmp_path: Path) -> None:
    store = LocalStore(tmp_path)
    # Heavy and slippery (a kilogram or so, friction 0.05): the hand cannot hold it.
    unholdable = SceneConfig(object_density_kg_m3=5000.0, object_friction=0.05)
    s = spec(n=1, shard_size=1, scene=unholdable, keep_rejected=True, max_attempts_per_trajectory=2)
    with pytest.raises(FinalizeError, match="no accepted episodes"):
        run_job(s, store)  # nothing accepted ...
    rejected = datasets.open(store.root / "datasets/ds-rejected")  # ... but the failures are kept
    assert rejected.manifest["kind"] == "rejected" and rejected.num_episodes == 2
    assert not rejected.episodes["verdict.success"].any()
    assert rejected.episodes["verdict.reason"].str.len().gt(0).all()


def test_s3_dataset_opens_through_the_reader(
    s3_store: ObjectStore, s3_server: S3Server, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    manifest = run_job(spec(n=1, shard_size=1, dataset="remote"), s3_store).manifest
    for name, value in s3_server.env().items():
        monkeypatch.setenv(name, value)
    monkeypatch.setenv("DEXFACTORY_CACHE", str(tmp_path / "cache"))
    ds = datasets.open(f"{s3_store.uri}/datasets/remote")
    assert ds.num_episodes == 1 and ds.manifest["files"] == manifest["files"]
    assert ds.torch()[0]["observation.images.left"].shape[0] == 3


def test_auto_is_the_shipped_policy_only_where_it_serves_and_beats_the_reference(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from dexfactory.jobs.lifecycle import resolved
    from dexfactory.rl.policy_record import PolicyRecord, shipped_record

    assert GenerationSpec().policy == "auto"  # chosen when the job is submitted, not when the spec is made
    for hand, shipped_id in (("shadow_hand", "default"), ("shadow_lite", "default-lite")):
        shipped = shipped_record(shipped_id)
        assert shipped is not None and shipped.spec.scene.hand == hand  # one shipped residual per hand
        expected = shipped_id if shipped.beats_reference() else "reference"
        assert resolved(GenerationSpec(scene=SceneConfig(hand=hand)), "job-a").policy == expected
    monkeypatch.setattr(PolicyRecord, "beats_reference", lambda self: False)  # one that lost is not chosen
    assert resolved(GenerationSpec(), "job-b").policy == "reference"
    assert resolved(GenerationSpec(policy="reference"), "job-c").policy == "reference"


def test_the_embedded_run_writes_a_job_record_and_reuses_what_it_finished(tmp_path: Path) -> None:
    from dexfactory.jobs.record import load_job
    from dexfactory.runs import RunStatus

    store = LocalStore(tmp_path)
    s = spec(n=2, shard_size=1, dataset="again")
    first = run_job(s, store)
    assert load_job(store, first.record.job_id).state == RunStatus.succeeded
    assert first.record.spec.policy == "reference" and first.shards_reused == 0 and first.accepted_now == 2
    second = run_job(s, store)  # the same spec: the same job, nothing generated again
    assert second.record.job_id == first.record.job_id and second.shards_reused == 2 and second.accepted_now == 0
    assert second.manifest["files"] == first.manifest["files"]
