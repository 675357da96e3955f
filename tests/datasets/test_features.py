"""The episode schema is the one declaration of a dataset's columns: what finalize writes as ``info.json``
``features``, what the data files hold, and the shapes the reader and the torch dataset hand out."""

import json
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from dexfactory.config import RenderConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec, GraspDataset
from dexfactory.datasets import open as open_dataset
from dexfactory.datasets.arrow import feature_values, frame_table
from dexfactory.datasets.features import (
    EPISODE_METADATA,
    PRIVILEGED,
    STATE,
    EpisodeSchema,
)
from dexfactory.generation.finalize import FinalizeError, finalize_job
from dexfactory.generation.hand_schema import episode_schema
from dexfactory.generation.shard import run_shard
from dexfactory.sim.hand import HAND_INFO
from dexfactory.sim.observation import hand_joint_names, privileged_blocks, privileged_state_size
from dexfactory.storage import LocalStore

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ds(tmp_path_factory: pytest.TempPathFactory) -> GraspDataset:
    """Two episodes of the four-fingered hand, one 32×48 camera: every size differs from the full hand's."""
    spec = GenerationSpec.model_validate({
        "num_trajectories": 2, "shard_size": 1, "seed": 3, "policy": "reference",
        "scene": {"hand": "shadow_lite"}, "render": RenderConfig(width=48, height=32).model_dump(),
        "dataset": DatasetTarget(id="lite").model_dump(),
    })  # fmt: skip
    store = LocalStore(tmp_path_factory.mktemp("store"))
    for index in range(spec.num_shards):
        run_shard(spec, "job-lite", index, store)
    finalize_job(spec, "job-lite", store)
    return open_dataset(store.root / "datasets" / "lite")


def test_info_features_are_the_declaration(ds: GraspDataset) -> None:
    declared = episode_schema("shadow_lite", ["left"], (32, 48), ds.fps)
    info = json.loads((ds.root / "meta/info.json").read_text())
    assert info["features"] == declared.info_features()
    assert ds.schema == declared
    assert declared["observation.images.left"].shape == (32, 48, 3)
    assert declared[STATE].names is not None and declared[STATE].shape == (len(declared[STATE].names),)
    # The data files hold exactly the declared columns, in order, vectors as fixed-size lists.
    schema = pq.read_schema(ds.data_files()[0])
    assert schema.names == [f.key for f in declared.data_features]
    assert schema.field(PRIVILEGED).type.list_size == declared[PRIVILEGED].shape[0]
    stats = json.loads((ds.root / "meta/stats.json").read_text())
    assert set(declared.stats_keys) <= set(stats)
    assert len(stats[STATE]["mean"]) == declared[STATE].shape[0]


def test_reader_and_torch_shapes_come_from_the_schema(ds: GraspDataset) -> None:
    n = ds.info["total_frames"]
    for feature in ds.schema.data_features:
        values = ds.arrays(feature.key)
        assert values.shape == (n, *feature.shape), feature.key
        assert values.dtype == np.dtype(feature.dtype), feature.key
    item = ds.torch()[3]
    for key in ("observation.state", "observation.contacts", "action"):
        assert tuple(item[key].shape) == ds.schema[key].shape, key
    h, w, c = ds.schema["observation.images.left"].shape
    assert tuple(item["observation.images.left"].shape) == (c, h, w)


def test_a_column_that_disagrees_with_its_declaration_is_refused(
    ds: GraspDataset,
) -> None:
    features = json.loads((ds.root / "meta/info.json").read_text())["features"]
    features[STATE]["shape"] = [features[STATE]["shape"][0] + 1]
    wider = EpisodeSchema.from_info(features)
    with pytest.raises(ValueError, match=r"observation\.state: .* stored, the schema declares"):
        feature_values(ds.table([STATE]), wider[STATE])
    features[STATE]["dtype"] = "float64"
    with pytest.raises(ValueError, match=r"'observation\.state' has dtype 'float64', this reader reads 'float32'"):
        EpisodeSchema.from_info(features)


def test_features_a_reader_does_not_use_are_left_out_and_lerobots_video_info_is_read(ds: GraspDataset) -> None:
    """A LeRobot dataset may declare more (``next.done``) and say less (no ``video.encoder``) than ours."""
    features = json.loads((ds.root / "meta/info.json").read_text())["features"]
    features["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
    del features["observation.images.left"]["info"]["video.encoder"]
    schema = EpisodeSchema.from_info(features)
    assert "next.done" not in [f.key for f in schema.features]
    video = schema["observation.images.left"].video
    assert video is not None and video.encoder is None and video.height == 32 and video.codec == "h264"
    assert "video.encoder" not in schema["observation.images.left"].lerobot()["info"]


def test_the_shard_writer_refuses_columns_the_schema_does_not_declare() -> None:
    schema = episode_schema("shadow_hand", [], (64, 64), 10)
    n = 4
    columns: dict[str, Any] = {
        f.key: np.zeros((n, *f.shape) if f.shape != (1,) else n, dtype=f.dtype) for f in schema.data_features
    }
    assert frame_table(schema, columns).num_rows == n
    with pytest.raises(ValueError, match=r"observation\.state: \(33,\) per frame, the schema declares \(34,\)"):
        frame_table(schema, {**columns, STATE: np.zeros((n, 33), np.float32)})
    with pytest.raises(ValueError, match=r"missing \{'action'\}"):
        frame_table(schema, {k: v for k, v in columns.items() if k != "action"})


def test_privileged_size_is_the_total_of_its_blocks_and_the_shipped_policy_reads_it() -> None:
    n_fingers, n_joints = HAND_INFO["shadow_hand"].n_fingers, len(hand_joint_names("shadow_hand"))
    blocks = privileged_blocks(n_fingers, n_joints)
    assert len({b.name for b in blocks}) == len(blocks)
    assert privileged_state_size(n_fingers, n_joints) == sum(b.size for b in blocks)
    schema = episode_schema("shadow_hand", [], (64, 64), 10)
    assert schema[PRIVILEGED].shape == (privileged_state_size(n_fingers, n_joints),)
    # The shipped residual policy reads s_t followed by the shape φ (5 numbers): its layout must not move.
    with zipfile.ZipFile(ROOT / "checkpoints/default/model.zip") as archive:
        observation_shape = json.loads(archive.read("data"))["observation_space"]["_shape"]
    assert observation_shape == [schema[PRIVILEGED].shape[0] + 5]


def test_every_episode_metadata_column_is_documented(ds: GraspDataset) -> None:
    assert set(ds.episodes.columns) >= set(EPISODE_METADATA)
    written = pq.read_schema(next((ds.root / "meta/dexfactory").glob("*.parquet"))).names
    assert sorted(written) == sorted(EPISODE_METADATA)


def test_a_finalize_refusal_names_the_dataset_as_its_owner_does(ds: GraspDataset, tmp_path: Path) -> None:
    """A tenant's dataset lives at ``<tenant>/<id>`` in the store; its owner knows it as ``<id>``."""
    store = LocalStore(tmp_path)
    shutil.copytree(ds.root, tmp_path / "datasets" / "alpha" / "lite")
    shutil.copytree(ds.root.parent.parent / "jobs" / "job-lite", tmp_path / "jobs" / "job-other")
    spec = GenerationSpec.model_validate({"num_trajectories": 2, "shard_size": 1, "dataset": {"id": "lite"}})
    with pytest.raises(FinalizeError, match=r"^dataset 'lite' already exists; set dataset\.append=true"):
        finalize_job(spec, "job-other", store, dataset_id="alpha/lite")
