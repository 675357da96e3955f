"""BC training benchmark: the in-memory mixing loader alone, full training steps, and ``ds.torch()`` as the
baseline, in the same run.

    python bench/bc_train.py [--episodes 24] [--size 96] [--dataset PATH] [--threads 2] [--epochs 3]

Without ``--dataset`` it generates a small dataset first (reference skill, not timed) into a temporary
folder. ``loader_samples_per_s``: shuffled, augmented batches of 64 from the decoded arrays (what training
draws); ``train_samples_per_s``: ``train_bc``'s own figure (sampling + forward + backward + step);
``baseline_torch_samples_per_s``: the dataset's per-frame torch Dataset through a shuffled DataLoader. The
loader should be at least 1.5× the training rate. Last line: JSON.
"""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from dexfactory.bc.data import build_data
from dexfactory.bc.spec import BCRunSpec, DatasetMix, Inputs, Optimisation
from dexfactory.bc.train import train_bc
from dexfactory.config import RenderConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec, layout
from dexfactory.datasets import open as open_dataset
from dexfactory.generation.embedded import run_job
from dexfactory.storage import LocalStore
from torch.utils.data import DataLoader

TENANT = "bench"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=24, help="more than ds.torch() caches (16)")
    parser.add_argument("--size", type=int, default=96, help="rendered and training image size, px")
    parser.add_argument("--dataset", type=Path, default=None, help="a finalized dataset folder (else generate)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--loader-batches", type=int, default=200)
    parser.add_argument("--baseline-batches", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="dexfactory-bench-bc-") as tmp:
        store = LocalStore(Path(tmp) / "store")
        target = store.path(layout.dataset_prefix(layout.tenant_dataset_id(TENANT, "bench")).rstrip("/"))
        generate_s = 0.0
        if args.dataset is None:
            t0 = time.perf_counter()
            spec = GenerationSpec(
                num_trajectories=args.episodes, shard_size=args.episodes, seed=1, policy="reference",
                render=RenderConfig(width=args.size, height=args.size), dataset=DatasetTarget(id="bench"),
            )  # fmt: skip
            scratch = LocalStore(Path(tmp) / "scratch")
            run_job(spec, scratch)
            shutil.copytree(scratch.path(layout.dataset_prefix("bench").rstrip("/")), target)
            generate_s = time.perf_counter() - t0
        else:
            shutil.copytree(args.dataset, target)
        dataset = open_dataset(target)
        size = min(args.size, int(dataset.schema[layout.image_key(dataset.cameras[0])].shape[0]))
        crop = size - 8  # ±4 px random shift, as in the first measurement (NOTES)
        bc = BCRunSpec(
            datasets=[DatasetMix(id="bench")],
            inputs=Inputs(camera=dataset.cameras[0], image_size=size, crop=crop),
            optimisation=Optimisation(epochs=args.epochs),
        )
        t0 = time.perf_counter()
        data, _ = build_data([(dataset, 1.0)], bc)
        decode_s = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        batch = bc.optimisation.batch_size
        data.sample(rng, batch)
        t0 = time.perf_counter()
        for _ in range(args.loader_batches):
            data.sample(rng, batch)
        loader = args.loader_batches * batch / (time.perf_counter() - t0)

        record = train_bc(bc, "bc-000000000000-00000000", store, TENANT)

        frames = DataLoader(dataset.torch(), batch_size=batch, shuffle=True, num_workers=0)
        t0 = time.perf_counter()
        seen = 0
        for i, item in enumerate(frames):
            seen += len(item["action"])
            if i + 1 >= args.baseline_batches:
                break
        baseline = seen / (time.perf_counter() - t0)
    train = record.train_samples_per_s or 0.0
    result = {
        "device": "cpu",
        "threads": args.threads,
        "episodes": dataset.num_episodes,
        "frames": int(dataset.info["total_frames"]),
        "image_size": size,
        "crop": crop,
        "generate_s": round(generate_s, 1),
        "decode_s": round(decode_s, 2),
        "decode_frames_per_s": round((data.train_frames + data.val_frames) / decode_s, 1),
        "loader_samples_per_s": round(loader, 1),
        "train_samples_per_s": round(train, 1),
        "loader_over_train": round(loader / train, 2) if train else None,
        "baseline_torch_samples_per_s": round(baseline, 1),
        "final_train_loss": record.curves[-1]["train_loss"] if record.curves else None,
        "final_val_loss": record.curves[-1]["val_loss"] if record.curves else None,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
