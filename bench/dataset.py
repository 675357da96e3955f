"""Dataset benchmark: writing shards to each backend, and reading frames back.

    python bench/dataset.py [--episodes 16] [--shard-size 4] [--size 128] [--repeats 3]

Episodes are generated once (not timed), then written as shards + finalize to the local backend and to a
real S3 server (SeaweedFS on loopback, started here in a folder of its own, as the factory runs it). Reading
compares the PyTorch Dataset (frames decoded from MP4) with just the arrays from Parquet, and fetches the
dataset back from SeaweedFS (``open("s3://…")``: every file checked against the manifest), in the same run.
Last line: JSON.
"""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq
from dexfactory.config import RenderConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec
from dexfactory.datasets import open as open_dataset
from dexfactory.generation.finalize import finalize_job
from dexfactory.generation.shard import ShardEpisodes, generate_shard, write_shard
from dexfactory.storage import LocalStore, ObjectStore, S3Settings, S3Store

from services import seaweedfs


def write_all(spec: GenerationSpec, shards: list[ShardEpisodes], store: ObjectStore, job_id: str) -> tuple[float, int]:
    """Seconds to write every shard and finalize, and the bytes the dataset holds."""
    start = time.perf_counter()
    for episodes in shards:
        write_shard(spec, job_id, episodes, store)
    manifest = finalize_job(spec, job_id, store)
    wall = time.perf_counter() - start
    return wall, sum(f["size"] for f in manifest["files"].values())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--shard-size", type=int, default=4)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    spec = GenerationSpec(
        num_trajectories=args.episodes,
        shard_size=args.shard_size,
        seed=1,
        render=RenderConfig(width=args.size, height=args.size),
        dataset=DatasetTarget(id="bench"),
    )
    print(f"generating {args.episodes} accepted episodes ({args.size}x{args.size}) ...", flush=True)
    shards = [generate_shard(spec, k) for k in range(spec.num_shards)]

    result: dict[str, float | int | str] = {"episodes": args.episodes, "image_size": args.size,
                                            "store": f"seaweedfs {seaweedfs.version()}"}  # fmt: skip
    tmp = Path(tempfile.mkdtemp(prefix="dexfactory-bench-"))
    admin = seaweedfs.Identity.generate("bench", "Admin")
    server = seaweedfs.SeaweedFS(tmp / "seaweedfs", [admin])
    try:
        with server.running():
            measure(args, spec, shards, tmp, server, admin, result)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    # Standard names of the issue: the local backend's figures first.
    result["write_mb_per_s"] = result["local_write_mb_per_s"]
    result["episodes_per_s"] = result["local_episodes_per_s"]
    print(json.dumps(result))


def measure(
    args: argparse.Namespace,
    spec: GenerationSpec,
    shards: list[ShardEpisodes],
    tmp: Path,
    server: seaweedfs.SeaweedFS,
    admin: seaweedfs.Identity,
    result: dict[str, float | int | str],
) -> None:
    """Write to both backends, read the local copy, fetch the S3 one back."""
    for backend in ("local", "s3"):
        walls, size = [], 0
        for r in range(args.repeats):
            store: ObjectStore
            if backend == "local":
                store = LocalStore(tmp / f"local-{r}")
            else:
                store = S3Store(S3Settings(endpoint=server.endpoint, bucket=f"bench-{r}", access_key=admin.access_key,
                                           secret_key=admin.secret_key))  # fmt: skip
            wall, size = write_all(spec, shards, store, f"job-{r}")
            walls.append(wall)
        median = statistics.median(walls)
        result[f"{backend}_write_mb_per_s"] = size / 1e6 / median
        result[f"{backend}_episodes_per_s"] = args.episodes / median
        result["dataset_mb"] = size / 1e6
        print(
            f"{backend}: {size / 1e6:.1f} MB in {median:.2f} s "
            f"({size / 1e6 / median:.1f} MB/s, {args.episodes / median:.1f} episodes/s)"
        )

    ds = open_dataset(tmp / "local-0" / "datasets" / "bench")
    n = ds.info["total_frames"]
    raw, decoded = [], []
    for _ in range(args.repeats):
        start = time.perf_counter()
        for path in ds.data_files():
            table = pq.read_table(path, columns=["observation.state", "observation.contacts", "action"])
            for name in table.column_names:
                table.column(name).combine_chunks().flatten().to_numpy()
        raw.append(n / (time.perf_counter() - start))
        torch_ds = ds.torch(cache_episodes=4)
        start = time.perf_counter()
        for i in range(len(torch_ds)):
            torch_ds[i]
        decoded.append(n / (time.perf_counter() - start))
    result["read_frames_per_s"] = statistics.median(decoded)
    result["read_frames_per_s_raw_parquet"] = statistics.median(raw)
    result["read_decode_cost_ratio"] = statistics.median(raw) / statistics.median(decoded)
    print(
        f"read: {result['read_frames_per_s']:.0f} frames/s through the PyTorch Dataset (decoding), "
        f"{result['read_frames_per_s_raw_parquet']:.0f} frames/s raw Parquet arrays"
    )

    # Fetch back what S3 holds, into a fresh cache each time (as a trainer on another machine would).
    os.environ |= {"DEXFACTORY_S3_ENDPOINT": server.endpoint, "DEXFACTORY_S3_ACCESS_KEY": admin.access_key,
                   "DEXFACTORY_S3_SECRET_KEY": admin.secret_key}  # fmt: skip
    fetches = []
    for r in range(args.repeats):
        os.environ["DEXFACTORY_CACHE"] = str(tmp / f"cache-{r}")
        start = time.perf_counter()
        fetched = open_dataset(f"s3://bench-{r}/datasets/bench")
        fetches.append(time.perf_counter() - start)
        assert fetched.info["total_frames"] == n
    result["s3_fetch_mb_per_s"] = float(result["dataset_mb"]) / statistics.median(fetches)
    print(f"s3 fetch: {result['s3_fetch_mb_per_s']:.1f} MB/s (every file checked against the manifest)")


if __name__ == "__main__":
    main()
