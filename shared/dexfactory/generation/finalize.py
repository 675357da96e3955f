"""Finalize: merge a job's shards into a dataset in the LeRobot v3.0 layout, manifest last.

Each shard becomes one data file and one video file per camera (``dexfactory.datasets.writer``: videos are
copied, never re-encoded; data files get global episode and frame indices). Appending a later job adds files
and rewrites only the small metadata files. What is generation's here: the shard records, which episodes a
dataset takes (accepted, or the kept rejected ones), the hand's schema and the job's entry in the manifest.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from dexfactory.datasets import layout
from dexfactory.datasets.arrow import read_parquet_bytes
from dexfactory.datasets.manifest import load_manifest
from dexfactory.datasets.spec import GenerationSpec, rejected_dataset_id
from dexfactory.datasets.writer import DatasetWriter, EpisodeEntry
from dexfactory.generation.hand_schema import episode_schema
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

#: Shard-record fields that are not episode metadata (LeRobot's rows carry the length and locations).
_LOCAL = {"image_moments", "length", "from_frame"}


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
    writer = DatasetWriter(store, dataset_id, schema, cameras, signature, spec.task, old)
    attempted = accepted_count = rejected_count = 0
    for rec in records:
        attempted += rec["attempted"]
        accepted_count += rec["accepted"]
        rejected_count += sum(not e["accepted"] for e in rec["episodes"])
        chosen = [(k, e) for k, e in enumerate(rec["episodes"]) if e["accepted"] == accepted]
        if not chosen:
            continue
        shard = rec["shard_index"]
        table = read_parquet_bytes(store.get_bytes(layout.shard_data_key(job_id, shard)))
        keep = pa.array(np.isin(table.column("episode_index").to_numpy(), np.array([k for k, _ in chosen])))
        episodes = [
            EpisodeEntry(
                local_index=k, length=int(e["length"]), from_frame=e.get("from_frame", 0),
                image_moments=e.get("image_moments", {}),
                metadata={"job_id": job_id, "shard_index": shard, **{n: v for n, v in e.items() if n not in _LOCAL}},
            )
            for k, e in chosen
        ]  # fmt: skip
        video_keys = {c: layout.shard_video_key(job_id, shard, c) for c in cameras}
        videos = {c: (key, rec["files"][key]) for c, key in video_keys.items()}
        writer.add_data_file(table.filter(keep), episodes, videos)
    if not writer.episode_rows and old is None:
        raise FinalizeError(f"job {job_id} produced no {'accepted' if accepted else 'rejected'} episodes")
    job = {
        "job_id": job_id, "spec": spec.model_dump(mode="json"), "policy": spec.policy,
        "attempted": attempted, "accepted": accepted_count, "rejected_kept": rejected_count,
        "yield": accepted_count / attempted if attempted else 0.0,
    }  # fmt: skip
    kind = "accepted" if accepted else "rejected"
    manifest: dict[str, Any] = writer.finish(job, kind, robot_type=f"{spec.scene.hand}_floating_wrist")
    return manifest
