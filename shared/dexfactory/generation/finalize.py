"""Finalize: merge a job's shards into a dataset in the LeRobot v3.0 layout, manifest last.

Each shard becomes one data file and one video file per camera (videos are copied, never re-encoded;
data files get global episode and frame indices). Appending a later job adds files and rewrites only the
small metadata files. A reader never sees a half-written dataset: ``manifest.json``, the last object
written, is what makes a dataset (or its new version) exist.
"""

from __future__ import annotations

import hashlib
from datetime import UTC, datetime
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from dexfactory.code_version import code_version
from dexfactory.datasets import layout
from dexfactory.datasets.arrow import feature_values, parquet_bytes, read_parquet_bytes
from dexfactory.datasets.manifest import load_manifest
from dexfactory.datasets.spec import GenerationSpec, rejected_dataset_id
from dexfactory.datasets.stats import aggregate_image_moments, vector_stats
from dexfactory.generation.hand_schema import episode_schema
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

#: Shard-record fields that are not episode metadata (LeRobot's rows carry the length and locations).
_SHARD_LOCAL = {"image_moments", "length", "from_frame"}


class FinalizeError(RuntimeError):
    """The job cannot be finalized (missing shards, a dataset that exists, incompatible append)."""


def finalize_job(
    spec: GenerationSpec,
    job_id: str,
    store: ObjectStore,
    *,
    accepted: bool = True,
    dataset_id: str | None = None,
) -> dict[str, Any]:
    """Write the job's episodes (accepted ones, or with ``accepted=False`` the kept rejected ones) into the
    dataset and return its manifest. Idempotent: finalizing a job twice changes nothing."""
    dataset_id = dataset_id or spec.target.id
    # Messages name the dataset as its owner does (the job's id), not by its place in the store.
    shown = spec.target.id if accepted else rejected_dataset_id(spec.target.id)
    prefix = layout.dataset_prefix(dataset_id)
    records = []
    for index in range(spec.num_shards):
        try:
            records.append(store.get_json(layout.shard_record_key(job_id, index)))
        except ObjectNotFoundError:
            raise FinalizeError(
                f"job {job_id}: shard {index} has not finished; finalize runs after all shards"
            ) from None
    old = load_manifest(store, dataset_id)
    if old is not None and job_id in {j["job_id"] for j in old["jobs"]}:
        return old
    if old is not None and not spec.target.append and accepted:
        raise FinalizeError(f"dataset {shown!r} already exists; set dataset.append=true to add to it")

    fps = int(records[0]["fps"])
    cameras = list(records[0]["cameras"])
    # What every episode of a dataset must share: the same features, shapes and frame rate.
    signature = {"fps": fps, "cameras": sorted(cameras), "hand": spec.scene.hand,
                 "image_size": list(records[0]["image_size"]) if cameras else None}  # fmt: skip
    height, width = records[0]["image_size"]
    schema = episode_schema(spec.scene.hand, cameras, (height, width), fps)
    if old is not None and old.get("signature") != signature:
        differ = {k: (old.get("signature", {}).get(k), v) for k, v in signature.items()
                  if old.get("signature", {}).get(k) != v}  # fmt: skip
        raise FinalizeError(f"cannot append to {shown!r}: (dataset, this job) differ in {differ}")
    # Task indices stay stable across appends: a new task string is added at the end.
    tasks = list(old["tasks"]) if old else []
    if spec.task not in tasks:
        tasks.append(spec.task)
    task_index = tasks.index(spec.task)
    files: dict[str, dict[str, Any]] = dict(old["files"]) if old else {}
    episode0 = old["info"]["total_episodes"] if old else 0
    frame0 = old["info"]["total_frames"] if old else 0
    data_file0 = old["counts"]["data_files"] if old else 0
    meta_file0 = old["counts"]["episode_files"] if old else 0

    def put(key: str, data: bytes, content_type: str = "application/octet-stream") -> None:
        store.put_bytes(prefix + key, data, content_type)
        files[key] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}

    episode_rows: list[dict[str, Any]] = []
    ours: list[dict[str, Any]] = []
    columns: dict[str, list[np.ndarray]] = {k: [] for k in schema.stats_keys}
    moments: dict[str, list[dict[str, list[float]]]] = {c: [] for c in cameras}
    episode, frame, data_file = episode0, frame0, data_file0
    attempted = accepted_count = rejected_count = 0
    for rec in records:
        attempted += rec["attempted"]
        accepted_count += rec["accepted"]
        rejected_count += sum(not e["accepted"] for e in rec["episodes"])
        chosen = [(k, e) for k, e in enumerate(rec["episodes"]) if e["accepted"] == accepted]
        if not chosen:
            continue
        table = read_parquet_bytes(store.get_bytes(layout.shard_data_key(job_id, rec["shard_index"])))
        local = table.column("episode_index").to_numpy()
        keep_local = np.array([k for k, _ in chosen])
        table = table.filter(pa.array(np.isin(local, keep_local)))
        local = table.column("episode_index").to_numpy()
        remap = {k: episode + n for n, (k, _) in enumerate(chosen)}
        n_rows = table.num_rows
        table = table.set_column(
            table.schema.get_field_index("episode_index"),
            "episode_index",
            pa.array(np.vectorize(remap.get)(local).astype(np.int64)),
        )
        table = table.set_column(
            table.schema.get_field_index("index"),
            "index",
            pa.array(np.arange(frame, frame + n_rows, dtype=np.int64)),
        )
        table = table.set_column(
            table.schema.get_field_index("task_index"), "task_index", pa.array(np.full(n_rows, task_index, np.int64))
        )
        chunk, file_index = layout.chunk_file(data_file)
        put(
            layout.DATA_PATH.format(chunk_index=chunk, file_index=file_index),
            parquet_bytes(table),
            "application/vnd.apache.parquet",
        )
        for key in schema.stats_keys:
            columns[key].append(feature_values(table, schema[key]))
        for camera in cameras:
            src = layout.shard_video_key(job_id, rec["shard_index"], camera)
            dst = layout.VIDEO_PATH.format(video_key=layout.image_key(camera), chunk_index=chunk, file_index=file_index)
            store.copy(src, prefix + dst)
            files[dst] = rec["files"][src]
        row = frame
        for k, e in chosen:
            length = int(e["length"])
            lerobot_row: dict[str, Any] = {
                "episode_index": remap[k], "tasks": [spec.task], "length": length,
                "data/chunk_index": chunk, "data/file_index": file_index,
                "dataset_from_index": row, "dataset_to_index": row + length,
            }  # fmt: skip
            for camera in cameras:
                key = layout.image_key(camera)
                lerobot_row[f"videos/{key}/chunk_index"] = chunk
                lerobot_row[f"videos/{key}/file_index"] = file_index
                lerobot_row[f"videos/{key}/from_timestamp"] = e["from_frame"] / fps
                lerobot_row[f"videos/{key}/to_timestamp"] = (e["from_frame"] + length) / fps
                moments[camera].append(e["image_moments"][camera])
            meta_chunk, meta_file = layout.chunk_file(meta_file0)
            lerobot_row["meta/episodes/chunk_index"] = meta_chunk
            lerobot_row["meta/episodes/file_index"] = meta_file
            episode_rows.append(lerobot_row)
            ours.append(
                _flatten(
                    {
                        "episode_index": remap[k],
                        "job_id": job_id,
                        "shard_index": rec["shard_index"],
                        **{n: v for n, v in e.items() if n not in _SHARD_LOCAL},
                    }
                )
            )
            row += length
        episode += len(chosen)
        frame += n_rows
        data_file += 1

    if not episode_rows and old is None:
        raise FinalizeError(f"job {job_id} produced no {'accepted' if accepted else 'rejected'} episodes")
    meta_chunk, meta_file = layout.chunk_file(meta_file0)
    if episode_rows:
        put(
            layout.EPISODES_PATH.format(chunk_index=meta_chunk, file_index=meta_file),
            parquet_bytes(pa.Table.from_pylist(episode_rows)),
            "application/vnd.apache.parquet",
        )
        put(
            layout.EPISODE_METADATA_PATH.format(file_index=meta_file0),
            parquet_bytes(pa.Table.from_pylist(ours)),
            "application/vnd.apache.parquet",
        )
    tasks_df = pd.DataFrame({"task_index": np.arange(len(tasks), dtype=np.int64)}, index=pd.Index(tasks, name="task"))
    put(layout.TASKS_PATH, parquet_bytes(pa.Table.from_pandas(tasks_df)), "application/vnd.apache.parquet")

    # Statistics over the whole dataset: earlier data files are read back (cheap: arrays only); image
    # statistics combine the per-episode moments kept in the manifest.
    if old is not None:
        for n in range(data_file0):
            chunk, fi = layout.chunk_file(n)
            t = read_parquet_bytes(store.get_bytes(prefix + layout.DATA_PATH.format(chunk_index=chunk, file_index=fi)))
            for key in schema.stats_keys:
                columns[key].append(feature_values(t, schema[key]))
    all_moments = {c: [*(old["image_moments"][c] if old else []), *moments[c]] for c in cameras}
    stats: dict[str, Any] = {k: vector_stats(np.concatenate(v)) for k, v in columns.items() if v}
    for camera in cameras:
        if all_moments[camera]:
            stats[layout.image_key(camera)] = aggregate_image_moments(all_moments[camera])
    put(layout.STATS_PATH, _json(stats), "application/json")

    info = {
        "codebase_version": "v3.0", "robot_type": f"{spec.scene.hand}_floating_wrist",
        "total_episodes": episode, "total_frames": frame, "total_tasks": len(tasks),
        "chunks_size": layout.CHUNKS_SIZE, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
        "fps": fps, "splits": {"train": f"0:{episode}"},
        "data_path": layout.DATA_PATH, "video_path": layout.VIDEO_PATH if cameras else None,
        "features": schema.info_features(),
    }  # fmt: skip
    put(layout.INFO_PATH, _json(info), "application/json")

    jobs = [*(old["jobs"] if old else []), {
        "job_id": job_id, "spec": spec.model_dump(mode="json"), "policy": spec.policy,
        "attempted": attempted, "accepted": accepted_count, "rejected_kept": rejected_count,
        "yield": accepted_count / attempted if attempted else 0.0,
        "episodes": [episode0, episode], "finalized_at": datetime.now(UTC).isoformat(),
    }]  # fmt: skip
    manifest = {
        "dataset_id": dataset_id,
        "kind": "accepted" if accepted else "rejected",
        "created_at": old["created_at"] if old else datetime.now(UTC).isoformat(),
        "updated_at": datetime.now(UTC).isoformat(),
        "code_version": code_version(),
        "info": {"fps": fps, "total_episodes": episode, "total_frames": frame},
        "counts": {
            "attempted": sum(j["attempted"] for j in jobs),
            "accepted": sum(j["accepted"] for j in jobs),
            "episodes": episode,
            "frames": frame,
            "data_files": data_file,
            "episode_files": meta_file0 + (1 if episode_rows else 0),
        },
        "yield": sum(j["accepted"] for j in jobs) / max(1, sum(j["attempted"] for j in jobs)),
        "policies": sorted({j["policy"] for j in jobs}),
        "cameras": cameras,
        "signature": signature,
        "tasks": tasks,
        "jobs": jobs,
        "image_moments": all_moments,
        "files": dict(sorted(files.items())),
    }
    store.put_json(prefix + layout.MANIFEST_PATH, manifest)  # last: the dataset (version) now exists
    return manifest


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
    import json

    return json.dumps(value, indent=2).encode()
