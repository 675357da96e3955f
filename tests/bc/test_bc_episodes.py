"""BC data from datasets whose episode indices are not 0..n-1 (an imported dataset keeps its own): the
train/validation split and the frames it loads follow the indices the frames carry."""

import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from dexfactory.bc.data import build_data, episode_indices, split_episodes
from dexfactory.datasets import layout
from dexfactory.datasets.reader import GraspDataset
from dexfactory.storage import LocalStore

from tests.bc.conftest import TENANT, small_spec

#: Episode e of the generated dataset becomes episode 10 + 3e.
RENUMBER = (10, 3)


def renumbered(store: LocalStore, dataset_id: str, target: Path) -> GraspDataset:
    """A copy of the store's dataset with every episode_index (data files and both episode tables) mapped
    e → 10 + 3e, as an imported dataset might number them."""
    source = store.path(layout.dataset_prefix(layout.tenant_dataset_id(TENANT, dataset_id)).rstrip("/"))
    shutil.copytree(source, target)
    tables = ("data/*/*.parquet", "meta/episodes/*/*.parquet", "meta/dexfactory/*.parquet")
    for path in [p for pattern in tables for p in target.glob(pattern)]:
        table = pq.read_table(path)
        at = table.schema.get_field_index("episode_index")
        column = table.column(at)
        shifted = pa.array([RENUMBER[0] + RENUMBER[1] * int(e) for e in column.to_pylist()], column.type)
        pq.write_table(table.set_column(at, table.schema.field(at), shifted), path)
    return GraspDataset(target)


def test_the_split_takes_the_episode_indices_it_is_given() -> None:
    episodes = np.array([3, 7, 11, 40, 41], dtype=np.int64)
    train, val = split_episodes(episodes, 0.4, np.random.default_rng(0))
    assert len(val) == 2 and len(train) == 3
    assert sorted([*train, *val]) == episodes.tolist()  # a partition of exactly these indices
    assert list(train) == sorted(train) and list(val) == sorted(val)
    # On 0..n-1 it is the split it always was (the same draws pick the same positions).
    same = split_episodes(np.arange(5), 0.4, np.random.default_rng(0))
    assert [episodes[list(s)].tolist() for s in same] == [train.tolist(), val.tolist()]


def test_a_dataset_numbered_otherwise_loads_the_same_frames(store: LocalStore, tmp_path: Path) -> None:
    original = GraspDataset(store.path(layout.dataset_prefix(layout.tenant_dataset_id(TENANT, "sim")).rstrip("/")))
    other = renumbered(store, "sim", tmp_path / "imported")
    n = original.num_episodes
    assert episode_indices(other).tolist() == [RENUMBER[0] + RENUMBER[1] * e for e in range(n)]
    spec = small_spec()
    (expected, normalization) = build_data([(original, 1.0)], spec)
    (data, _) = build_data([(other, 1.0)], spec, normalization)
    assert data.train_frames == expected.train_frames > 0 and data.val_frames == expected.val_frames > 0
    for mine, theirs in ((data.train[0], expected.train[0]), (data.val[0], expected.val[0])):
        assert mine.images is not None and theirs.images is not None
        np.testing.assert_array_equal(mine.images, theirs.images)  # each episode's video, not another's
        for field in ("state", "contacts", "actions", "targets"):
            np.testing.assert_array_equal(getattr(mine, field), getattr(theirs, field))
