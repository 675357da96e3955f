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

import pyarrow as pa
import pyarrow.parquet as pq

from dexfactory.datasets import layout
from dexfactory.datasets.manifest import load_manifest, write_dataset_marker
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


def _parquet_columns(data: bytes) -> set[str]:
    return set(pq.read_schema(pa.BufferReader(data)).names)


def validate(source: ObjectStore, sizes: dict[str, int]) -> dict[str, Any]:
    """The source's ``meta/info.json`` when it has what BC needs, else one error listing every problem."""
    problems: list[str] = []
    try:
        info = json.loads(source.get_bytes(layout.INFO_PATH))
    except ObjectNotFoundError:
        raise DatasetImportError([f"{layout.INFO_PATH} is missing: not a LeRobot v3.0 dataset"]) from None
    except ValueError:
        raise DatasetImportError([f"{layout.INFO_PATH} is not JSON"]) from None
    if info.get("codebase_version") != "v3.0":
        problems.append(
            f"{layout.INFO_PATH}: codebase_version is {info.get('codebase_version')!r}, not 'v3.0' "
            "(convert it with LeRobot's v2.1 → v3.0 script)"
        )
    if not isinstance(info.get("fps"), int | float):
        problems.append(f"{layout.INFO_PATH}: no fps")
    features: dict[str, Any] = info.get("features") or {}
    for key, what in REQUIRED_FEATURES.items():
        if key not in features:
            problems.append(f"feature {key!r} is missing: add {what} to every frame and to info.json's features")
        elif features[key].get("dtype") != "float32":
            problems.append(f"feature {key!r}: dtype {features[key].get('dtype')!r}, BC reads float32")
    cameras = [k.removeprefix(IMAGE_PREFIX) for k, f in features.items() if k.startswith(IMAGE_PREFIX)]
    videos = [c for c in cameras if features[IMAGE_PREFIX + c].get("dtype") == "video"]
    if not videos:
        problems.append(
            "no image feature: add a camera as observation.images.<camera> (dtype video, MP4 files under videos/)"
        )
    data = [k for k in sizes if k.startswith("data/") and k.endswith(".parquet")]
    if not data:
        problems.append("no data files: the frames go in data/chunk-XXX/file-XXX.parquet")
    else:
        have = _parquet_columns(source.get_bytes(data[0]))
        wanted = [k for k in REQUIRED_FEATURES if k in features] + ["episode_index"]
        if absent := [k for k in wanted if k not in have]:
            problems.append(f"{data[0]} lacks the columns {absent}")
    for camera in videos:
        folder = f"videos/{IMAGE_PREFIX}{camera}/"
        if not any(k.startswith(folder) and k.endswith(".mp4") for k in sizes):
            problems.append(f"no video files for camera {camera!r}: expected {folder}chunk-XXX/file-XXX.mp4")
    episodes = [k for k in sizes if k.startswith("meta/episodes/") and k.endswith(".parquet")]
    if not episodes:
        problems.append("no episode files: meta/episodes/chunk-XXX/file-XXX.parquet")
    else:
        have = _parquet_columns(source.get_bytes(episodes[0]))
        wanted = ["episode_index", "length"] + [
            f"videos/{IMAGE_PREFIX}{c}/{part}"
            for c in videos
            for part in ("chunk_index", "file_index", "from_timestamp")
        ]
        if missing := [c for c in wanted if c not in have]:
            problems.append(f"{episodes[0]} lacks the columns {missing}")
    if layout.STATS_PATH not in sizes:
        problems.append(f"{layout.STATS_PATH} is missing: BC normalises state and action with its mean and std")
    else:
        stats = json.loads(source.get_bytes(layout.STATS_PATH))
        if missing := [k for k in ("observation.state", "action") if k not in stats]:
            problems.append(f"{layout.STATS_PATH} lacks statistics of {missing}")
    if problems:
        raise DatasetImportError(problems)
    return {**info, "cameras": videos}


def _source_hashes(source: ObjectStore) -> dict[str, str]:
    try:
        manifest = json.loads(source.get_bytes(layout.MANIFEST_PATH))
    except ObjectNotFoundError:
        return {}
    return {k: str(v["sha256"]) for k, v in manifest.get("files", {}).items()}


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
        info = validate(source, sizes)
        hashes = _source_hashes(source)
    except DatasetImportError:
        raise
    except (StorageError, ValueError) as exc:  # the source's, not ours: the client named it
        raise ImportSourceError([f"cannot read the source {source_uri}: {exc}"]) from None
    prefix = layout.dataset_prefix(store_id)
    files: dict[str, dict[str, Any]] = {}
    mismatched: list[str] = []
    for key in sorted(sizes):
        data = source.get_bytes(key)
        digest = hashlib.sha256(data).hexdigest()
        if key in hashes and hashes[key] != digest:
            mismatched.append(key)
            continue
        dest.put_bytes(prefix + key, data)
        files[key] = {"sha256": digest, "size": len(data)}
    if mismatched:
        dest.delete_prefix(prefix)
        raise DatasetImportError([f"{', '.join(mismatched[:5])}: do not match the source manifest's SHA-256"])
    episode_files = [k for k in files if k.startswith("meta/episodes/") and k.endswith(".parquet")]
    episode_index = [
        int(e)
        for k in episode_files
        for e in pq.read_table(pa.BufferReader(dest.get_bytes(prefix + k)), columns=["episode_index"])
        .column("episode_index")
        .to_pylist()
    ]
    if not any(k.startswith("meta/dexfactory/") for k in files):  # the reader joins ours onto LeRobot's rows
        key = layout.EPISODE_METADATA_PATH.format(file_index=0)
        data = _ours(sorted(episode_index))
        dest.put_bytes(prefix + key, data)
        files[key] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    tasks: list[str] = []
    if layout.TASKS_PATH in files:
        table = pq.read_table(pa.BufferReader(dest.get_bytes(prefix + layout.TASKS_PATH)))
        column = "task" if "task" in table.column_names else table.column_names[-1]
        tasks = [str(t) for t in table.column(column).to_pylist()]
    n_episodes = int(info.get("total_episodes", len(episode_index)))
    n_frames = int(info.get("total_frames", 0))
    stamp = datetime.now(UTC).isoformat()
    manifest = {
        "dataset_id": store_id,
        "kind": "accepted",
        "created_at": stamp,
        "updated_at": stamp,
        "code_version": "imported",
        "source": {"uri": source_uri, "had_manifest": bool(hashes), "imported_at": stamp},
        "info": {"fps": int(info["fps"]), "total_episodes": n_episodes, "total_frames": n_frames},
        "counts": {
            "attempted": n_episodes,
            "accepted": n_episodes,
            "episodes": n_episodes,
            "frames": n_frames,
            "data_files": sum(k.startswith("data/") for k in files),
            "episode_files": len(episode_files),
        },
        "yield": 1.0,
        "policies": [],
        "cameras": info["cameras"],
        "tasks": tasks,
        "jobs": [],
        "files": dict(sorted(files.items())),
    }
    dest.put_json(prefix + layout.MANIFEST_PATH, manifest)  # last: the dataset now exists
    write_dataset_marker(dest, tenant, dataset_id, manifest)
    return manifest
