"""Dataset benchmark: writing shards to each backend, and reading frames back.

    python bench/dataset.py [--episodes 16] [--shard-size 4] [--size 128] [--repeats 3]

Episodes are generated once (not timed), then written as shards + finalize to the local backend and to a
real S3 endpoint (moto_server on loopback, started here). Reading compares the PyTorch Dataset (frames
decoded from MP4) with just the arrays from Parquet, in the same run. Last line: JSON.
"""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
import argparse
import json
import shutil
import statistics
import subprocess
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

from services.local_stack import free_port, moto_command, wait_until_listening


def _moto() -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    proc = subprocess.Popen(moto_command(port), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_until_listening(port)
    return proc, f"127.0.0.1:{port}"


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

    moto, endpoint = _moto()
    result: dict[str, float | int] = {"episodes": args.episodes, "image_size": args.size}
    tmp = Path(tempfile.mkdtemp(prefix="dexfactory-bench-"))
    try:
        for backend in ("local", "s3"):
            walls, size = [], 0
            for r in range(args.repeats):
                store: ObjectStore
                if backend == "local":
                    store = LocalStore(tmp / f"local-{r}")
                else:
                    store = S3Store(S3Settings(endpoint=endpoint, bucket=f"bench-{r}"))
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
        result["read_decode_cost_ratio"] = result["read_frames_per_s_raw_parquet"] / result["read_frames_per_s"]
        print(
            f"read: {result['read_frames_per_s']:.0f} frames/s through the PyTorch Dataset (decoding), "
            f"{result['read_frames_per_s_raw_parquet']:.0f} frames/s raw Parquet arrays"
        )
    finally:
        moto.terminate()
        moto.wait(timeout=10)
        shutil.rmtree(tmp, ignore_errors=True)
    # Standard names of the issue: the local backend's figures first.
    result["write_mb_per_s"] = result["local_write_mb_per_s"]
    result["episodes_per_s"] = result["local_episodes_per_s"]
    print(json.dumps(result))


if __name__ == "__main__":
    main()
