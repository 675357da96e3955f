"""Import demonstrations recorded elsewhere (LeRobot v3.0 layout) as a tenant's dataset.

A source is an object store (a folder under the server's import root, or an S3 prefix) holding one dataset.
It is checked for what BC needs — ``meta/info.json`` of ``codebase_version`` v3.0 declaring ``action``,
``observation.state``, ``observation.contacts`` and a video ``observation.images.<camera>``, its data, video,
episode and stats files — and every problem is reported at once. Then its LeRobot files are copied under
``datasets/<tenant>/<id>/``, a ``manifest.json`` in our format (SHA-256 per file; a source manifest's hashes
are verified) is written last, and the tenant's dataset marker after it, so listings and BC runs see it.

JSON and Parquet only (no simulator, no video codec): the API runs this in-process.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dexfactory.datasets import layout
from dexfactory.datasets.arrow import feature_values
from dexfactory.datasets.features import ACTION, CONTACTS, EPISODE_INDEX, EpisodeSchema, Feature
from dexfactory.datasets.manifest import load_manifest, manifest_files, write_dataset_marker
from dexfactory.skill.hand_info import HAND_INFO, HAND_VARIANTS, HandVariant
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore, StorageError, check_key

#: The frame features BC reads from the data files, and what each one is.
REQUIRED_FEATURES = {
    "observation.state": "proprioception (wrist position x, y, z first, then orientation and joints)",
    "observation.contacts": "binarized fingertip contacts (0 or 1 per finger)",
    "action": "wrist displacement and finger joint targets",
}
IMAGE_PREFIX = "observation.images."
#: Files copied from a source: LeRobot's folders. Anything else (a README, .gitattributes) is left behind.
COPIED = ("meta/", "data/", "videos/")


class DatasetImportError(ValueError):
    """A source that cannot be imported; ``problems`` lists each thing missing or wrong and how to fix it."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("; ".join(problems))
        self.problems = problems


class ImportSourceError(DatasetImportError):
    """The source itself is refused (outside the import root, no such folder, no import root)."""


class DatasetExistsError(ValueError):
    """The tenant already has a dataset of that id."""


@dataclass(frozen=True)
class ImportLimits:
    """What one import may copy: files and bytes."""

    max_files: int
    max_bytes: int


def local_source(import_root: str | Path | None, relative: str) -> Path:
    """The folder ``relative`` names under ``import_root``, resolved; refused when there is no root, when it
    is absolute or escapes the root (``..``, a symlink out), or is not a folder."""
    if import_root is None:
        raise ImportSourceError(
            ["local imports are disabled: this server has no import root (set DEXFACTORY_IMPORT_ROOT)"]
        )
    root = Path(import_root).resolve()
    if not relative or PurePosixPath(relative).is_absolute() or Path(relative).is_absolute():
        raise ImportSourceError([f"source local:{relative}: give a path relative to the import root"])
    folder = (root / relative).resolve()
    if not folder.is_relative_to(root):
        raise ImportSourceError([f"source local:{relative}: the path leaves the import root"])
    if not folder.is_dir():
        raise ImportSourceError([f"source local:{relative}: no such folder under the import root"])
    check_local_files(folder, root)
    return folder


def check_local_files(folder: Path, root: Path) -> None:
    """Refuse a folder whose files (or folders) are symlinks to somewhere outside ``root``."""
    root = root.resolve()
    outside = [p.relative_to(folder).as_posix() for p in folder.rglob("*") if not p.resolve().is_relative_to(root)]
    if outside:
        raise ImportSourceError([f"{', '.join(sorted(outside)[:5])}: links out of the import root; copy the files in"])


def _listing(source: ObjectStore, limits: ImportLimits) -> dict[str, int]:
    """The source's LeRobot files and their sizes, refused past the limits."""
    sizes: dict[str, int] = {}
    total = 0
    for key in source.list(""):
        if not key.startswith(COPIED):
            continue
        try:  # copied to <dataset prefix>/<key>: a key with '..' (or worse) would leave the tenant's prefix
            check_key(key)
        except ValueError:
            raise DatasetImportError([f"{key!r}: not a plain relative object key; rename it"]) from None
        if len(sizes) >= limits.max_files:
            raise DatasetImportError(
                [f"the source has more than {limits.max_files} files (the import_max_files limit): split it"]
            )
        sizes[key] = source.size(key)
        total += sizes[key]
        if total > limits.max_bytes:
            raise DatasetImportError(
                [f"the source holds more than {limits.max_bytes} bytes (the import_max_bytes limit): split it"]
            )
    return sizes


@dataclass(frozen=True)
class CheckedSource:
    """What ``validate`` found in a source that BC can read.

    :param info: its ``meta/info.json``.
    :param cameras: its video cameras (``observation.images.<camera>``).
    :param episodes: episode indices, ascending, as ``meta/episodes`` and the data files both name them.
    :param frames: frames in its data files.
    :param tasks: its tasks' texts, in ``meta/tasks.parquet`` order (empty when it has none).
    :param hashes: SHA-256 per file of the source's own ``manifest.json`` (empty when it has none).
    :param signature: what a mix of datasets must share (``fps``, ``cameras``, ``hand``, ``image_size``);
        ``hand`` is the variant whose contacts and action sizes it has, None when it matches none.
    """

    info: dict[str, Any]
    cameras: list[str]
    episodes: list[int]
    frames: int
    tasks: list[str]
    hashes: dict[str, str]
    signature: dict[str, Any]


def _json(source: ObjectStore, key: str) -> Any:
    try:
        return json.loads(source.get_bytes(key))
    except ValueError:
        raise DatasetImportError([f"{key} is not JSON: fix or re-export it"]) from None


def _parquet(source: ObjectStore, key: str, columns: list[str] | None = None) -> pa.Table:
    """A Parquet file of the source (only ``columns``: those it has of them)."""
    try:
        data = pa.BufferReader(source.get_bytes(key))
        if columns is not None:
            names = set(pq.read_schema(data).names)
            columns = [c for c in columns if c in names]
        return pq.read_table(data, columns=columns)
    except pa.ArrowException as exc:
        raise DatasetImportError([f"{key} is not a readable Parquet file ({exc}): re-export it"]) from None


def _stored_as_declared(stored: pa.DataType, feature: Feature) -> bool:
    """Whether a vector feature's column is stored as LeRobot writes it: a fixed-size list of float32 of its
    declared width (a plain float32 column for a width of 1), whatever its list's child is named."""
    if feature.shape == (1,):
        return bool(stored == pa.float32())
    return bool(
        pa.types.is_fixed_size_list(stored)
        and stored.list_size == feature.shape[0]
        and stored.value_type == pa.float32()
    )


def _whole_fps(fps: Any) -> int | None:
    """``info.json``'s fps as a whole number of frames per second, else None (frames are found in the
    videos at ``episode's from_timestamp × fps``, an index)."""
    if isinstance(fps, bool) or not isinstance(fps, int | float) or fps <= 0 or fps != int(fps):
        return None
    return int(fps)


def _hand(schema: EpisodeSchema) -> HandVariant | None:
    """The hand variant whose fingertip contacts and action have these sizes, if exactly one has."""
    sizes = (schema[CONTACTS].shape, schema[ACTION].shape)
    matches = [
        hand for hand in HAND_VARIANTS if sizes == ((HAND_INFO[hand].n_fingers,), (HAND_INFO[hand].action_size,))
    ]
    return matches[0] if len(matches) == 1 else None


def _info_schema(info: Any, problems: list[str]) -> tuple[int | None, EpisodeSchema | None]:
    """fps and the schema of ``info.json``, each None (and ``problems`` saying why) where it is unusable."""
    if info.get("codebase_version") != "v3.0":
        problems.append(
            f"{layout.INFO_PATH}: codebase_version is {info.get('codebase_version')!r}, not 'v3.0' "
            "(convert it with LeRobot's v2.1 → v3.0 script)"
        )
    fps = _whole_fps(info.get("fps"))
    if fps is None:
        problems.append(
            f"{layout.INFO_PATH}: fps is {info.get('fps')!r}; it must be a whole number of frames per second"
        )
    features = info.get("features")
    if not isinstance(features, dict) or not all(isinstance(e, dict) for e in features.values()):
        problems.append(f"{layout.INFO_PATH}: features must be an object of one object per feature")
        return fps, None
    for key, what in REQUIRED_FEATURES.items():
        if key not in features:
            problems.append(f"feature {key!r} is missing: add {what} to every frame and to info.json's features")
    try:
        schema = EpisodeSchema.from_info(features)
    except (KeyError, TypeError, ValueError) as exc:
        problems.append(f"{layout.INFO_PATH}: features: {exc}")
        return fps, None
    for key in REQUIRED_FEATURES:
        if key in features and len(schema[key].shape) != 1:
            problems.append(f"feature {key!r}: shape {list(schema[key].shape)}, BC reads a vector ([D])")
    if not any(f.dtype == "video" for f in schema.features):
        problems.append(
            "no image feature: add a camera as observation.images.<camera> (dtype video, MP4 files under videos/)"
        )
    return fps, schema if all(k in features for k in REQUIRED_FEATURES) else None


def _check_data(
    source: ObjectStore, data_files: list[str], schema: EpisodeSchema, problems: list[str]
) -> dict[int, int]:
    """Frames per episode of the data files, each file checked to store BC's columns as declared (every
    vector a fixed-size list of float32 of its declared width) and to hold finite numbers only."""
    frames: dict[int, int] = {}
    for key in data_files:
        table = _parquet(source, key, [*REQUIRED_FEATURES, EPISODE_INDEX])
        if absent := [k for k in [*REQUIRED_FEATURES, EPISODE_INDEX] if k not in table.column_names]:
            problems.append(f"{key} lacks the columns {absent}")
            continue
        episode = table.column(EPISODE_INDEX)
        if not pa.types.is_integer(episode.type):
            problems.append(f"{key}: {EPISODE_INDEX} is {episode.type}, not an integer")
            continue
        for name in REQUIRED_FEATURES:
            stored = table.schema.field(name).type
            if not _stored_as_declared(stored, schema[name]):
                width = schema[name].shape[0]
                problems.append(
                    f"{key}: column {name!r} is {stored}, {layout.INFO_PATH} declares {width} float32 per frame "
                    f"(cast it with pyarrow to pa.list_(pa.float32(), {width}))"
                )
                continue
            values = feature_values(table.select([name]), schema[name])
            if not np.isfinite(values).all():
                bad = np.unique(np.asarray(episode)[~np.isfinite(values).all(axis=1)])
                problems.append(f"{key}: {name!r} holds NaN or infinite values (episodes {bad[:5].tolist()}): fix them")
        for e, n in zip(*np.unique(np.asarray(episode), return_counts=True), strict=True):
            frames[int(e)] = frames.get(int(e), 0) + int(n)
    return frames


def _check_episodes(
    source: ObjectStore,
    episode_files: list[str],
    cameras: list[str],
    frames: dict[int, int] | None,
    problems: list[str],
) -> list[int]:
    """The episode indices of ``meta/episodes``, checked to have the columns the reader finds videos by and
    to list exactly the data files' episodes (``frames``: frames per episode; None: not compared), each
    with its number of frames."""
    wanted = ["episode_index", "length"] + [
        f"videos/{IMAGE_PREFIX}{c}/{part}" for c in cameras for part in ("chunk_index", "file_index", "from_timestamp")
    ]
    lengths: dict[int, int] = {}
    before = len(problems)
    for key in episode_files:
        table = _parquet(source, key, wanted)
        if missing := [c for c in wanted if c not in table.column_names]:
            problems.append(f"{key} lacks the columns {missing}")
            continue
        for e, n in zip(table.column("episode_index").to_pylist(), table.column("length").to_pylist(), strict=True):
            if int(e) in lengths:
                problems.append(f"{key}: episode {e} is listed twice in meta/episodes")
            lengths[int(e)] = int(n)
    if frames is None or len(problems) > before:
        return sorted(lengths)
    if only_data := sorted(set(frames) - set(lengths))[:5]:
        problems.append(f"episodes {only_data} have frames in the data files but no row in meta/episodes")
    if only_meta := sorted(set(lengths) - set(frames))[:5]:
        problems.append(f"episodes {only_meta} are in meta/episodes but have no frames in the data files")
    if wrong := [e for e in sorted(lengths) if e in frames and frames[e] != lengths[e]][:5]:
        problems.append(
            "meta/episodes' length differs from the frames in the data files for episodes "
            + ", ".join(f"{e} ({lengths[e]} vs {frames[e]})" for e in wrong)
        )
    return sorted(lengths)


def _check_stats(source: ObjectStore, schema: EpisodeSchema, problems: list[str]) -> None:
    stats = _json(source, layout.STATS_PATH)
    for key in ("observation.state", "action"):
        entry = stats.get(key) if isinstance(stats, dict) else None
        width = schema[key].shape[0]
        moments = [entry.get(m) if isinstance(entry, dict) else None for m in ("mean", "std")]
        if not all(isinstance(m, list) and len(m) == width for m in moments):
            problems.append(f"{layout.STATS_PATH}: {key} needs a mean and a std of {width} numbers each")
        elif not np.isfinite(np.asarray(moments, dtype=np.float64)).all():
            problems.append(f"{layout.STATS_PATH}: the mean or std of {key} is not finite")


def _source_hashes(source: ObjectStore, sizes: dict[str, int], problems: list[str]) -> dict[str, str]:
    """SHA-256 per file of the source's ``manifest.json``, if it has one (ours, or another tool's)."""
    try:
        manifest = _json(source, layout.MANIFEST_PATH)
    except ObjectNotFoundError:
        return {}
    files = manifest_files(manifest)
    if files is None:
        problems.append(
            f"{layout.MANIFEST_PATH} is not a manifest of {{'files': {{key: {{'sha256': …}}}}}}: remove it or fix it"
        )
        return {}
    return {k: v["sha256"] for k, v in files.items() if k in sizes}


def validate(source: ObjectStore, sizes: dict[str, int]) -> CheckedSource:
    """What BC needs of ``source``, checked: ``meta/info.json``, every data file (columns, types, finite
    values), the episode files against the data, the videos and the stats. Raises one error listing every
    problem found."""
    try:
        info = _json(source, layout.INFO_PATH)
    except ObjectNotFoundError:
        raise DatasetImportError([f"{layout.INFO_PATH} is missing: not a LeRobot v3.0 dataset"]) from None
    if not isinstance(info, dict):
        raise DatasetImportError([f"{layout.INFO_PATH} must be a JSON object (LeRobot's info.json)"])
    problems: list[str] = []
    fps, schema = _info_schema(info, problems)
    cameras = (
        [] if schema is None else [f.key.removeprefix(IMAGE_PREFIX) for f in schema.features if f.dtype == "video"]
    )
    data_files = sorted(k for k in sizes if k.startswith("data/") and k.endswith(".parquet"))
    episode_files = sorted(k for k in sizes if k.startswith("meta/episodes/") and k.endswith(".parquet"))
    if not data_files:
        problems.append("no data files: the frames go in data/chunk-XXX/file-XXX.parquet")
    if not episode_files:
        problems.append("no episode files: meta/episodes/chunk-XXX/file-XXX.parquet")
    for camera in cameras:
        folder = f"videos/{IMAGE_PREFIX}{camera}/"
        if not any(k.startswith(folder) and k.endswith(".mp4") for k in sizes):
            problems.append(f"no video files for camera {camera!r}: expected {folder}chunk-XXX/file-XXX.mp4")
    if layout.STATS_PATH not in sizes:
        problems.append(f"{layout.STATS_PATH} is missing: BC normalises state and action with its mean and std")
    hashes = _source_hashes(source, sizes, problems)
    episodes: list[int] = []
    frames: dict[int, int] = {}
    if schema is not None and data_files and episode_files:
        before = len(problems)
        frames = _check_data(source, data_files, schema, problems)
        compared = frames if len(problems) == before else None  # a file refused above is not counted
        episodes = _check_episodes(source, episode_files, cameras, compared, problems)
        if layout.STATS_PATH in sizes:
            _check_stats(source, schema, problems)
    total_frames = sum(frames.values())
    for field, counted in (("total_episodes", len(episodes)), ("total_frames", total_frames)):
        declared = info.get(field)
        if not problems and declared is not None and declared != counted:
            problems.append(f"{layout.INFO_PATH}: {field} is {declared!r}, the files hold {counted}: correct it")
    tasks: list[str] = []
    if layout.TASKS_PATH in sizes:
        table = _parquet(source, layout.TASKS_PATH)
        column = "task" if "task" in table.column_names else table.column_names[-1]
        tasks = [str(t) for t in table.column(column).to_pylist()]
    if problems:
        raise DatasetImportError(problems)
    assert schema is not None and fps is not None  # no problems: both were read
    image = schema[layout.image_key(cameras[0])].shape
    signature = {"fps": fps, "cameras": sorted(cameras), "hand": _hand(schema), "image_size": list(image[:2])}
    return CheckedSource(
        info=info, cameras=cameras, episodes=episodes, frames=total_frames, tasks=tasks, hashes=hashes,
        signature=signature,
    )  # fmt: skip


def _ours(episodes: list[int]) -> bytes:
    """Our per-episode metadata for demos that have none: the episode index and where it came from."""
    table = pa.table({"episode_index": pa.array(episodes, pa.int64()), "policy": ["imported"] * len(episodes)})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return bytes(sink.getvalue().to_pybytes())


def import_dataset(
    source: ObjectStore,
    dest: ObjectStore,
    tenant: str,
    dataset_id: str,
    *,
    source_uri: str,
    limits: ImportLimits,
) -> dict[str, Any]:
    """Validate ``source``, copy it to the tenant's ``dataset_id`` in ``dest``, write its manifest and marker;
    return the manifest. Raises ``DatasetExistsError`` when the id is taken, ``DatasetImportError`` otherwise."""
    store_id = layout.tenant_dataset_id(tenant, dataset_id)
    if load_manifest(dest, store_id) is not None:
        raise DatasetExistsError(f"dataset {dataset_id!r} exists; import under another dataset_id")
    try:
        sizes = _listing(source, limits)
        checked = validate(source, sizes)
    except DatasetImportError:
        raise
    except (StorageError, ValueError) as exc:  # the source's, not ours: the client named it
        raise ImportSourceError([f"cannot read the source {source_uri}: {exc}"]) from None
    prefix = layout.dataset_prefix(store_id)
    try:
        manifest = _copy(source, dest, store_id, sizes, checked, source_uri)
    except BaseException:
        dest.delete_prefix(prefix)  # nothing half-copied stays behind
        raise
    dest.put_json(prefix + layout.MANIFEST_PATH, manifest)  # last: the dataset now exists
    write_dataset_marker(dest, tenant, dataset_id, manifest)
    return manifest


def _copy(
    source: ObjectStore,
    dest: ObjectStore,
    store_id: str,
    sizes: dict[str, int],
    checked: CheckedSource,
    source_uri: str,
) -> dict[str, Any]:
    """Copy the source's files to the dataset ``store_id``, each checked against the source manifest's
    SHA-256 where it has one; return the manifest to write."""
    prefix = layout.dataset_prefix(store_id)
    files: dict[str, dict[str, Any]] = {}
    mismatched: list[str] = []
    for key in sorted(sizes):
        data = source.get_bytes(key)
        digest = hashlib.sha256(data).hexdigest()
        if key in checked.hashes and checked.hashes[key] != digest:
            mismatched.append(key)
            continue
        dest.put_bytes(prefix + key, data)
        files[key] = {"sha256": digest, "size": len(data)}
    if mismatched:
        raise DatasetImportError([f"{', '.join(mismatched[:5])}: do not match the source manifest's SHA-256"])
    if not any(k.startswith("meta/dexfactory/") for k in files):  # the reader joins ours onto LeRobot's rows
        key = layout.EPISODE_METADATA_PATH.format(file_index=0)
        data = _ours(checked.episodes)
        dest.put_bytes(prefix + key, data)
        files[key] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    n_episodes, n_frames = len(checked.episodes), checked.frames
    stamp = datetime.now(UTC).isoformat()
    return {
        "dataset_id": store_id,
        "kind": "accepted",
        "created_at": stamp,
        "updated_at": stamp,
        "code_version": "imported",
        "source": {"uri": source_uri, "had_manifest": bool(checked.hashes), "imported_at": stamp},
        "info": {"fps": checked.signature["fps"], "total_episodes": n_episodes, "total_frames": n_frames},
        "counts": {
            "attempted": n_episodes,
            "accepted": n_episodes,
            "episodes": n_episodes,
            "frames": n_frames,
            "data_files": sum(k.startswith("data/") for k in files),
            "episode_files": sum(k.startswith("meta/episodes/") for k in files),
        },
        "yield": 1.0,
        "policies": [],
        "cameras": checked.cameras,
        "tasks": checked.tasks,
        "jobs": [],
        "signature": checked.signature,
        "files": dict(sorted(files.items())),
    }
