"""Writing a dataset in the LeRobot v3.0 layout: data files, videos, episode tables, tasks, stats, info, and
``manifest.json`` last.

``DatasetWriter`` appends one data file (and one video file per camera) at a time, each holding whole
episodes, with global episode and frame indices; ``finish`` writes the small metadata files, recomputes the
statistics over the whole dataset and, last, the manifest: a reader never sees a half-written dataset (or
version of one). It knows the format only: where the episodes come from is the caller's (``generation``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from dexfactory.code_version import code_version
from dexfactory.datasets import layout
from dexfactory.datasets.arrow import feature_values, parquet_bytes, read_parquet_bytes
from dexfactory.datasets.features import EpisodeSchema
from dexfactory.datasets.stats import aggregate_image_moments, vector_stats
from dexfactory.storage.base import ObjectStore

PARQUET = "application/vnd.apache.parquet"


@dataclass(frozen=True)
class EpisodeEntry:
    """One episode of a data file being added: its index in the file's ``episode_index`` column, its frames
    (``length``, starting at ``from_frame`` of the file's videos), each camera's image moments, and the
    metadata its row in ``meta/dexfactory/`` gets (nested dicts are flattened to ``a.b`` columns)."""

    local_index: int
    length: int
    from_frame: int
    image_moments: dict[str, dict[str, list[float]]]
    metadata: dict[str, Any]


class DatasetWriter:
    """Adds episodes to the dataset ``dataset_id`` (a new one, or the one ``old`` is the manifest of).

    :param schema: the episodes' features, recorded by ``cameras``; :param signature: what every episode of
    the dataset shares (the caller has checked that ``old``'s is the same); :param task: the task string of
    the added episodes."""

    def __init__(
        self,
        store: ObjectStore,
        dataset_id: str,
        schema: EpisodeSchema,
        cameras: list[str],
        signature: dict[str, Any],
        task: str,
        old: dict[str, Any] | None,
    ) -> None:
        self.store, self.dataset_id, self.schema, self.signature, self.old = store, dataset_id, schema, signature, old
        self.prefix = layout.dataset_prefix(dataset_id)
        self.fps, self.cameras = int(signature["fps"]), list(cameras)
        # Task indices stay stable across appends: a new task string is added at the end.
        self.tasks = list(old["tasks"]) if old else []
        if task not in self.tasks:
            self.tasks.append(task)
        self.task, self.task_index = task, self.tasks.index(task)
        self.files: dict[str, dict[str, Any]] = dict(old["files"]) if old else {}
        self.episode0 = self.episode = old["info"]["total_episodes"] if old else 0
        self.frame = old["info"]["total_frames"] if old else 0
        self.data_file0 = self.data_file = old["counts"]["data_files"] if old else 0
        self.meta_file = old["counts"]["episode_files"] if old else 0
        self.episode_rows: list[dict[str, Any]] = []
        self.metadata_rows: list[dict[str, Any]] = []
        self.columns: dict[str, list[np.ndarray]] = {k: [] for k in schema.stats_keys}
        self.moments: dict[str, list[dict[str, list[float]]]] = {c: [] for c in self.cameras}

    def _put(self, key: str, data: bytes, content_type: str = "application/octet-stream") -> None:
        self.store.put_bytes(self.prefix + key, data, content_type)
        self.files[key] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}

    def add_data_file(
        self, table: pa.Table, episodes: list[EpisodeEntry], videos: dict[str, tuple[str, dict[str, Any]]]
    ) -> None:
        """Add ``table`` (the frames of ``episodes``, in their order) as the next data file, and each
        camera's video (``camera → (store key, its file record)``), copied as it is, as its video file."""
        remap = {e.local_index: self.episode + n for n, e in enumerate(episodes)}
        n_rows = table.num_rows
        local = table.column("episode_index").to_numpy()
        for name, values in (
            ("episode_index", np.vectorize(remap.get)(local).astype(np.int64)),
            ("index", np.arange(self.frame, self.frame + n_rows, dtype=np.int64)),
            ("task_index", np.full(n_rows, self.task_index, np.int64)),
        ):
            table = table.set_column(table.schema.get_field_index(name), name, pa.array(values))
        chunk, file_index = layout.chunk_file(self.data_file)
        self._put(layout.DATA_PATH.format(chunk_index=chunk, file_index=file_index), parquet_bytes(table), PARQUET)
        for key in self.schema.stats_keys:
            self.columns[key].append(feature_values(table, self.schema[key]))
        for camera in self.cameras:
            src, record = videos[camera]
            dst = layout.VIDEO_PATH.format(video_key=layout.image_key(camera), chunk_index=chunk, file_index=file_index)
            self.store.copy(src, self.prefix + dst)
            self.files[dst] = record
        meta_chunk, meta_file = layout.chunk_file(self.meta_file)
        row = self.frame
        for e in episodes:
            lerobot_row: dict[str, Any] = {
                "episode_index": remap[e.local_index], "tasks": [self.task], "length": e.length,
                "data/chunk_index": chunk, "data/file_index": file_index,
                "dataset_from_index": row, "dataset_to_index": row + e.length,
            }  # fmt: skip
            for camera in self.cameras:
                key = layout.image_key(camera)
                lerobot_row[f"videos/{key}/chunk_index"] = chunk
                lerobot_row[f"videos/{key}/file_index"] = file_index
                lerobot_row[f"videos/{key}/from_timestamp"] = e.from_frame / self.fps
                lerobot_row[f"videos/{key}/to_timestamp"] = (e.from_frame + e.length) / self.fps
                self.moments[camera].append(e.image_moments[camera])
            lerobot_row["meta/episodes/chunk_index"] = meta_chunk
            lerobot_row["meta/episodes/file_index"] = meta_file
            self.episode_rows.append(lerobot_row)
            self.metadata_rows.append(_flatten({"episode_index": remap[e.local_index], **e.metadata}))
            row += e.length
        self.episode += len(episodes)
        self.frame += n_rows
        self.data_file += 1

    def finish(self, job: dict[str, Any], kind: str, robot_type: str) -> dict[str, Any]:
        """Write the metadata files and, last, the manifest, with ``job`` (what added these episodes) after the
        earlier jobs; ``kind`` is "accepted" or "rejected". Returns the manifest."""
        old, cameras = self.old, self.cameras
        meta_chunk, meta_file = layout.chunk_file(self.meta_file)
        if self.episode_rows:
            episodes_key = layout.EPISODES_PATH.format(chunk_index=meta_chunk, file_index=meta_file)
            self._put(episodes_key, parquet_bytes(pa.Table.from_pylist(self.episode_rows)), PARQUET)
            metadata_key = layout.EPISODE_METADATA_PATH.format(file_index=self.meta_file)
            self._put(metadata_key, parquet_bytes(pa.Table.from_pylist(self.metadata_rows)), PARQUET)
        tasks = pd.DataFrame(
            {"task_index": np.arange(len(self.tasks), dtype=np.int64)}, index=pd.Index(self.tasks, name="task")
        )
        self._put(layout.TASKS_PATH, parquet_bytes(pa.Table.from_pandas(tasks)), PARQUET)
        old_moments = old["image_moments"] if old else {c: [] for c in cameras}
        moments = {c: [*old_moments[c], *self.moments[c]] for c in cameras}
        self._put(layout.STATS_PATH, _json(self._stats(moments)), "application/json")
        info = {
            "codebase_version": "v3.0", "robot_type": robot_type,
            "total_episodes": self.episode, "total_frames": self.frame, "total_tasks": len(self.tasks),
            "chunks_size": layout.CHUNKS_SIZE, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
            "fps": self.fps, "splits": {"train": f"0:{self.episode}"},
            "data_path": layout.DATA_PATH, "video_path": layout.VIDEO_PATH if cameras else None,
            "features": self.schema.info_features(),
        }  # fmt: skip
        self._put(layout.INFO_PATH, _json(info), "application/json")
        jobs = [*(old["jobs"] if old else []), {**job, "episodes": [self.episode0, self.episode]}]
        jobs[-1]["finalized_at"] = datetime.now(UTC).isoformat()
        attempted, accepted = sum(j["attempted"] for j in jobs), sum(j["accepted"] for j in jobs)
        manifest = {
            "dataset_id": self.dataset_id,
            "kind": kind,
            "created_at": old["created_at"] if old else datetime.now(UTC).isoformat(),
            "updated_at": datetime.now(UTC).isoformat(),
            "code_version": code_version(),
            "info": {"fps": self.fps, "total_episodes": self.episode, "total_frames": self.frame},
            "counts": {
                "attempted": attempted,
                "accepted": accepted,
                "episodes": self.episode,
                "frames": self.frame,
                "data_files": self.data_file,
                "episode_files": self.meta_file + (1 if self.episode_rows else 0),
            },
            "yield": accepted / max(1, attempted),
            "policies": sorted({j["policy"] for j in jobs}),
            "cameras": cameras,
            "signature": self.signature,
            "tasks": self.tasks,
            "jobs": jobs,
            "image_moments": moments,
            "files": dict(sorted(self.files.items())),
        }
        self.store.put_json(self.prefix + layout.MANIFEST_PATH, manifest)  # last: the dataset (version) now exists
        return manifest

    def _stats(self, moments: dict[str, list[dict[str, list[float]]]]) -> dict[str, Any]:
        """Statistics over the whole dataset: earlier data files are read back (cheap: arrays only); image
        statistics combine every episode's ``moments`` (kept in the manifest)."""
        columns = {k: list(v) for k, v in self.columns.items()}
        for n in range(self.data_file0):
            chunk, fi = layout.chunk_file(n)
            key = self.prefix + layout.DATA_PATH.format(chunk_index=chunk, file_index=fi)
            table = read_parquet_bytes(self.store.get_bytes(key))
            for name in self.schema.stats_keys:
                columns[name].append(feature_values(table, self.schema[name]))
        stats: dict[str, Any] = {k: vector_stats(np.concatenate(v)) for k, v in columns.items() if v}
        for camera, per_episode in moments.items():
            if per_episode:
                stats[layout.image_key(camera)] = aggregate_image_moments(per_episode)
        return stats


def _flatten(d: dict[str, Any], parent: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        name = f"{parent}.{k}" if parent else k
        if isinstance(v, dict):
            out.update(_flatten(v, name))
        else:
            out[name] = v
    return out


def _json(value: object) -> bytes:
    return json.dumps(value, indent=2).encode()
