"""Dataset statistics in LeRobot's ``meta/stats.json`` form: min, max, mean, std, count and quantiles
q01/q10/q50/q90/q99 per feature; images per channel with shape (3, 1, 1), pixels in [0, 1]."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
#: Every k-th frame of an episode goes into the image statistics.
IMAGE_STATS_STRIDE = 5


def vector_stats(x: np.ndarray) -> dict[str, Any]:
    """Stats of an (N, D) array, per dimension."""
    x = np.asarray(x, dtype=np.float64)
    out: dict[str, Any] = {
        "min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(), "count": [len(x)],
    }  # fmt: skip
    for q, values in zip(QUANTILES, np.quantile(x, QUANTILES, axis=0), strict=True):
        out[f"q{round(q * 100):02d}"] = values.tolist()
    return out


def image_moments(frames: NDArray[np.uint8]) -> dict[str, list[float]]:
    """Per-channel moments (count, sum, sumsq, min, max) of one episode's (T, H, W, 3) frames, pixels scaled
    to [0, 1]; ``aggregate_image_moments`` combines them across episodes."""
    x = frames[::IMAGE_STATS_STRIDE].reshape(-1, 3).astype(np.float64) / 255.0
    return {
        "count": [float(len(x))],
        "sum": x.sum(0).tolist(),
        "sumsq": (x * x).sum(0).tolist(),
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
    }


def aggregate_image_moments(moments: Sequence[dict[str, list[float]]]) -> dict[str, Any]:
    """Combine per-episode channel moments (count, sum, sumsq, min, max) into (3, 1, 1) image stats.

    Quantiles are not tracked for images; LeRobot's normalisers use mean/std (or ImageNet stats) for them.
    """
    count = sum(m["count"][0] for m in moments)
    s = np.sum([m["sum"] for m in moments], axis=0)
    ss = np.sum([m["sumsq"] for m in moments], axis=0)
    mean = s / count
    std = np.sqrt(np.maximum(ss / count - mean * mean, 0.0))

    def c11(v: np.ndarray) -> list[list[list[float]]]:
        return [[[float(x)]] for x in v]

    lo = np.min([m["min"] for m in moments], axis=0)
    hi = np.max([m["max"] for m in moments], axis=0)
    return {"min": c11(lo), "max": c11(hi), "mean": c11(mean), "std": c11(std), "count": [int(count)]}
