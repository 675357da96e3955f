"""The BC loss curve: training and validation MSE (normalised actions) per epoch."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any


def loss_curve_png(curve: Sequence[dict[str, Any]], path: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [p["epoch"] for p in curve]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot(epochs, [p["train_loss"] for p in curve], "o-", color="tab:blue", label="train")
    val = [(p["epoch"], p["val_loss"]) for p in curve if p.get("val_loss") is not None]
    if val:
        ax.plot(*zip(*val, strict=True), "s--", color="tab:orange", label="validation")
    ax.set(xlabel="epoch", ylabel="MSE (z-scored actions)", title=f"vision BC {title}".strip())
    if curve and min(p["train_loss"] for p in curve) > 0:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
