"""The learning curve: held-out success of the residual policy and of the reference skill vs timesteps."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any


def learning_curve_png(curve: Sequence[dict[str, Any]], path: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [p["timesteps"] for p in curve]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot(steps, [p["residual_success"] for p in curve], "o-", color="tab:blue", label="residual policy")
    ax.plot(steps, [p["reference_success"] for p in curve], "s--", color="tab:gray", label="reference skill")
    ax.set(
        xlabel="training timesteps",
        ylabel="held-out success rate",
        ylim=(0, 1.02),
        title=f"residual PPO {title}".strip(),
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
