"""The smoke's job, run from the host against the compose stack (deploy/compose_smoke.sh calls it).

Submits a small generation job through the API with the SDK (shard_size 1, so there are several shards to
spread over the sim workers), waits for it, downloads the dataset through the presigned S3 URLs the API hands
out (what a laptop does), opens it with ``dexfactory.datasets.open`` and checks its episodes against the job's
result. Prints one JSON line: the job's id, counts and timings.

    python deploy/compose_smoke_check.py URL KEY DOWNLOAD_DIR [--trajectories 6]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from dexfactory_sdk import Client, models


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url")
    parser.add_argument("key")
    parser.add_argument("download_dir")
    parser.add_argument("--trajectories", type=int, default=6)
    parser.add_argument("--size", type=int, default=32, help="image width and height")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds the job may take")
    args = parser.parse_args(argv)
    t0 = time.monotonic()
    with Client(args.url, args.key, timeout=60) as client:
        spec = models.GenerationSpec(
            num_trajectories=args.trajectories,
            shard_size=1,
            seed=7,
            render=models.RenderConfig(width=args.size, height=args.size),
            dataset=models.DatasetTarget(id="compose-smoke"),
        )
        job = client.create_job(spec)
        print(f"job {job.job_id}: {job.progress.shards_total} shards queued", file=sys.stderr, flush=True)
        job = client.wait_for_job(job.job_id, timeout=args.timeout)
        job_s = time.monotonic() - t0
        if job.state != "succeeded" or job.result is None:
            print(f"job {job.job_id} ended {job.state}: {job.errors}", file=sys.stderr)
            return 1
        manifest = client.get_dataset("compose-smoke")
        folder = client.download_dataset("compose-smoke", args.download_dir)
    import dexfactory.datasets as datasets  # the heavy package only for reading the files back

    episodes = len(datasets.open(str(folder)).episodes)
    summary = {
        "job_id": job.job_id,
        "state": job.state,
        "shards": job.progress.shards_total,
        "shards_done": job.progress.shards_done,
        "accepted": job.result.accepted,
        "attempted": job.result.attempted,
        "dataset_episodes": job.result.dataset_episodes,
        "manifest_files": len(manifest.files),
        "downloaded_episodes": episodes,
        "job_s": round(job_s, 1),
    }
    print(json.dumps(summary))
    ok = (
        job.progress.shards_total == args.trajectories
        and job.progress.shards_done == job.progress.shards_total
        and job.result.accepted == args.trajectories
        and episodes == job.result.dataset_episodes == job.result.accepted
    )
    if not ok:
        print("dataset check failed: episodes, accepted and shards disagree", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
