"""The importer refuses what the reader or BC could not use, with what is wrong, and leaves nothing behind;
what it accepts, the reader opens and BC mixes with generated data."""

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dexfactory.bc.data import BCDataError, open_store_dataset
from dexfactory.bc.train import _shared_signature
from dexfactory.config import RenderConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec, layout
from dexfactory.datasets import open as open_dataset
from dexfactory.datasets.importer import DatasetImportError, ImportLimits, import_dataset
from dexfactory.datasets.reader import DatasetError
from dexfactory.generation.embedded import run_job
from dexfactory.pictures import episode_contact_sheet
from dexfactory.storage import LocalStore

DATA = "data/chunk-000/file-000.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"
LIMITS = ImportLimits(max_files=1000, max_bytes=2**30)


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A generated dataset of 3 accepted episodes (32 px, reference skill) to build sources from."""
    store = LocalStore(tmp_path_factory.mktemp("generated"))
    spec = GenerationSpec(
        num_trajectories=3, shard_size=3, render=RenderConfig(width=32, height=32), seed=5, policy="reference",
        dataset=DatasetTarget(id="teleop"),
    )  # fmt: skip
    run_job(spec, store)
    return store.root / "datasets" / "teleop"


@pytest.fixture
def source(tmp_path: Path, generated: Path) -> Path:
    """The generated demos as a team's would be: no manifest of ours, no metadata of ours."""
    folder = tmp_path / "source"
    shutil.copytree(generated, folder)
    (folder / layout.MANIFEST_PATH).unlink()
    shutil.rmtree(folder / "meta/dexfactory")
    return folder


@pytest.fixture
def dest(tmp_path: Path) -> LocalStore:
    return LocalStore(tmp_path / "factory")


def run_import(source: Path, dest: LocalStore) -> dict[str, object]:
    return import_dataset(LocalStore(source), dest, "alpha", "demo", source_uri="local:source", limits=LIMITS)


def refused(source: Path, dest: LocalStore) -> str:
    with pytest.raises(DatasetImportError) as caught:
        run_import(source, dest)
    assert list(dest.list("datasets/")) == [], "a refused import left files behind"
    return " | ".join(caught.value.problems)


def edit_json(path: Path, change: Callable[[dict], object]) -> None:
    value = json.loads(path.read_text())
    change(value)
    path.write_text(json.dumps(value))


def edit_table(path: Path, change: Callable[[pa.Table], pa.Table]) -> None:
    pq.write_table(change(pq.read_table(path)), path)


def test_a_lerobot_dataset_with_more_features_and_less_video_info_imports_and_opens(
    source: Path, dest: LocalStore
) -> None:
    def lerobot_style(info: dict) -> None:
        info["features"]["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
        del info["features"]["observation.images.left"]["info"]["video.encoder"]

    edit_json(source / layout.INFO_PATH, lerobot_style)
    manifest = run_import(source, dest)
    dataset, ref = open_store_dataset(dest, "alpha/demo")
    assert ref.episodes == 3 and dataset.episode_frames(0).shape[1:] == (32, 32, 3)
    assert manifest["signature"] == {"fps": 10, "cameras": ["left"], "hand": "shadow_hand", "image_size": [32, 32]}


def test_imported_demos_mix_with_generated_data_of_their_hand(source: Path, dest: LocalStore, generated: Path) -> None:
    imported = run_import(source, dest)["signature"]
    made = json.loads((generated / layout.MANIFEST_PATH).read_text())["signature"]
    assert _shared_signature([("demo", imported), ("sim", made)]) == imported  # type: ignore[list-item]
    assert {k: imported[k] for k in made} == made  # type: ignore[index]


def test_episodes_are_found_by_their_index_when_it_is_not_their_row(source: Path, dest: LocalStore) -> None:
    renumber = {0: 0, 1: 2, 2: 5}

    def renumbered(table: pa.Table) -> pa.Table:
        column = pa.array([renumber[e] for e in table.column("episode_index").to_pylist()], pa.int64())
        return table.set_column(table.schema.get_field_index("episode_index"), "episode_index", column)

    edit_table(source / DATA, renumbered)
    edit_table(source / EPISODES, renumbered)
    run_import(source, dest)
    imported = open_dataset(dest.root / "datasets/alpha/demo")
    frames = imported.episode_frames(2)  # the generated dataset's episode 1
    assert len(frames) == int(imported.episodes.set_index("episode_index").loc[2, "length"])
    with pytest.raises(ValueError, match=r"no episode 1 \(its episode indices begin \[0, 2, 5\]\)"):
        imported.episode_frames(1)
    sheet = episode_contact_sheet(imported)  # first and last frames of episodes 0, 2 and 5 (no verdicts)
    assert sheet.shape[0] >= 32 and sheet.shape[1] >= 3 * 64


@pytest.mark.parametrize(
    ("damage", "says"),
    [
        (lambda s: (s / layout.INFO_PATH).write_text("[1, 2]"), "must be a JSON object"),
        (lambda s: edit_json(s / layout.INFO_PATH, lambda i: i.update(fps=29.97)), "fps is 29.97"),
        (lambda s: edit_json(s / layout.INFO_PATH, lambda i: i["features"].update(action="float32")),
         "one object per feature"),
        (lambda s: edit_json(s / layout.INFO_PATH, lambda i: i.update(total_episodes="three")),
         "total_episodes is 'three', the files hold 3"),
        (lambda s: edit_json(s / layout.INFO_PATH, lambda i: i.update(total_frames=1)), "total_frames is 1"),
        (lambda s: (s / layout.MANIFEST_PATH).write_text('{"files": ["a"]}'), "manifest.json is not a manifest"),
        (lambda s: (s / layout.MANIFEST_PATH).write_text('{"files": {"a": {"sha256": 7}}}'),
         "manifest.json is not a manifest"),
        (lambda s: (s / layout.TASKS_PATH).write_bytes(b"not parquet"), "meta/tasks.parquet is not a readable"),
        (lambda s: (s / layout.STATS_PATH).write_text("{"), "meta/stats.json is not JSON"),
        (lambda s: edit_json(s / layout.STATS_PATH, lambda t: t["action"].update(std=[1.0])),
         "action needs a mean and a std of"),
    ],
    ids=["info-list", "fps", "feature-string", "episodes-text", "frames-wrong", "manifest", "manifest-hash", "tasks",
         "stats", "stats-width"],
)  # fmt: skip
def test_a_malformed_source_is_refused_saying_what_is_wrong(
    source: Path, dest: LocalStore, damage: Callable[[Path], object], says: str
) -> None:
    damage(source)
    assert says in refused(source, dest)


def test_every_data_file_is_checked_for_columns_types_and_finite_values(source: Path, dest: LocalStore) -> None:
    table = pq.read_table(source / DATA)
    first, second = table.slice(0, 20), table.slice(20)
    pq.write_table(first, source / DATA)
    pq.write_table(second.drop_columns(["action"]), source / "data/chunk-000/file-001.parquet")
    assert "data/chunk-000/file-001.parquet lacks the columns ['action']" in refused(source, dest)

    state = second.column("observation.state").combine_chunks()
    as_lists = pa.array(state.to_pylist(), pa.list_(pa.float32()))  # what pandas writes
    pq.write_table(second.set_column(second.schema.get_field_index("observation.state"), "observation.state",
                                     as_lists), source / "data/chunk-000/file-001.parquet")  # fmt: skip
    assert "column 'observation.state' is list<" in refused(source, dest)

    action = np.array(second.column("action").combine_chunks().flatten(), np.float32).reshape(len(second), -1)
    action[3, 0] = np.nan
    flat = pa.FixedSizeListArray.from_arrays(pa.array(action.reshape(-1)), action.shape[1])
    episode = second.column("episode_index")[3].as_py()
    pq.write_table(second.set_column(second.schema.get_field_index("action"), "action", flat),
                   source / "data/chunk-000/file-001.parquet")  # fmt: skip
    assert f"'action' holds NaN or infinite values (episodes [{episode}])" in refused(source, dest)


def test_episode_files_must_list_the_data_files_episodes_with_their_lengths(source: Path, dest: LocalStore) -> None:
    def one_frame_each(table: pa.Table) -> pa.Table:
        lengths = pa.array([1, 1, 1], table.schema.field("length").type)
        return table.set_column(table.schema.get_field_index("length"), "length", lengths)

    edit_table(source / EPISODES, one_frame_each)
    assert "meta/episodes' length differs from the frames in the data files for episodes 0" in refused(source, dest)
    edit_table(source / EPISODES, lambda t: t.slice(0, 2))
    assert "episodes [2] have frames in the data files but no row in meta/episodes" in refused(source, dest)


def test_a_copy_that_fails_midway_leaves_nothing(
    source: Path, dest: LocalStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = {"n": 0}
    put = LocalStore.put_bytes

    def failing(self: LocalStore, key: str, data: bytes, content_type: str | None = None) -> None:
        calls["n"] += 1
        if calls["n"] == 4:
            raise OSError("disk full")
        put(self, key, data)

    monkeypatch.setattr(LocalStore, "put_bytes", failing)
    with pytest.raises(OSError, match="disk full"):
        run_import(source, dest)
    assert list(dest.list("datasets/")) == []


def test_the_reader_names_a_damaged_file(source: Path, dest: LocalStore) -> None:
    run_import(source, dest)
    folder = dest.root / "datasets/alpha/demo"
    video = next((folder / "videos").rglob("*.mp4"))
    video.write_bytes(video.read_bytes()[:200])
    dataset, _ = open_store_dataset(dest, "alpha/demo")
    with pytest.raises(DatasetError, match=r"\.mp4: not a readable video .* fetch the dataset again"):
        dataset.episode_frames(0)
    data = folder / DATA
    data.write_bytes(data.read_bytes()[:-100])
    with pytest.raises(DatasetError, match=r"file-000\.parquet: not a readable data file"):
        dataset.table()
    (folder / layout.MANIFEST_PATH).write_text('{"files": ')
    with pytest.raises(BCDataError, match=r"manifest\.json is not JSON"):
        open_store_dataset(dest, "alpha/demo")
    # the importer's rule for a manifest (a SHA-256 string per file), so what one refuses the other does
    (folder / layout.MANIFEST_PATH).write_text(json.dumps({"files": {layout.INFO_PATH: {"sha256": 7}}}))
    with pytest.raises(DatasetError, match="not a dexfactory manifest"):
        open_dataset(folder)
