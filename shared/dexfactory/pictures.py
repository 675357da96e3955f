"""Pictures people look at instead of reading numbers: a superquadric contact sheet and grasp strips."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw

from dexfactory.config import RandomizationConfig, SimConfig
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.rollout import Episode, rollout
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.params import SkillParams

if TYPE_CHECKING:
    from dexfactory.datasets.reader import GraspDataset

Image8 = NDArray[np.uint8]


def _label(img: Image8, text: str) -> Image8:
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    draw.rectangle([0, 0, pil.width, 13], fill=(0, 0, 0))
    draw.text((3, 1), text, fill=(255, 255, 255))
    return np.asarray(pil)


def grid(images: Sequence[Image8], columns: int) -> Image8:
    """Tile equally sized images row by row; missing cells are black."""
    h, w, _ = images[0].shape
    rows = -(-len(images) // columns)
    out = np.zeros((rows * h, columns * w, 3), dtype=np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, columns)
        out[r * h : (r + 1) * h, c * w : (c + 1) * w] = img
    return out


def shape_sweep(
    eps2_values: Sequence[float] = (0.1, 0.3, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0),
    eps1_values: Sequence[float] = (0.3, 1.0, 1.7),
    size: int = 192,
    renderer: FrameRenderer | None = None,
) -> Image8:
    """Contact sheet: superquadrics standing on the table, ε2 sweeping along a row, one row per ε1."""
    renderer = renderer or FrameRenderer(size, size)
    sim = GraspSimulation(SimConfig(randomization=RandomizationConfig.off()))
    tiles = []
    for e1 in eps1_values:
        for e2 in eps2_values:
            shape = ShapeParams(0.04, 0.04, 0.055, e1, e2)
            scene = sim.load(shape)
            d = sim.data
            assert d is not None
            mujoco.mj_resetData(scene.model, d)
            adr, wrist = scene.index.object_qpos, scene.index.wrist_qpos
            d.qpos[adr : adr + 3] = [0.0, 0.0, shape.a3]
            d.qpos[adr + 3 : adr + 7] = [0.9659, 0.0, 0.0, 0.2588]  # turned 30° to show the corners
            d.qpos[wrist : wrist + 3] = [0.0, 0.0, 5.0]  # hand out of sight
            mujoco.mj_forward(scene.model, d)
            img = renderer.render(scene.model, d, scene.index.cameras["closeup"])
            tiles.append(_label(img, f"e1={e1:.1f} e2={e2:.2f}"))
    return grid(tiles, len(eps2_values))


def grasp_strip(episodes: Sequence[Episode], camera: str = "left", frames_per_episode: int = 6) -> Image8:
    """One row per episode: evenly spaced frames from approach to hold, labelled with shape and verdict."""
    rows = []
    for ep in episodes:
        video = ep.frames[camera]
        picks = np.linspace(0, len(video) - 1, frames_per_episode).round().astype(int)
        tiles = [video[i] for i in picks]
        tiles[0] = _label(tiles[0], ep.shape.short_label())
        tiles[-1] = _label(tiles[-1], f"{ep.verdict.reason} lift {ep.verdict.lift_height_m * 100:.0f} cm")
        rows.append(np.concatenate(tiles, axis=1))
    return np.concatenate(rows, axis=0)


def successful_grasps(
    shapes: Sequence[ShapeParams],
    skills: Sequence[SkillParams],
    count: int,
    config: SimConfig,
    renderer: FrameRenderer,
    seed: int = 0,
) -> list[Episode]:
    """Roll out shapes in order until ``count`` episodes succeed (or the shapes run out)."""
    sim = GraspSimulation(config)
    found: list[Episode] = []
    for k, (shape, skill) in enumerate(zip(shapes, skills, strict=True)):
        ep = rollout(sim, shape, skill, seed + k, renderer=renderer)
        if ep.success:
            found.append(ep)
            if len(found) == count:
                break
    return found


def save(img: Image8, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path)
    return path


def episode_contact_sheet(
    dataset: GraspDataset, camera: str | None = None, max_episodes: int = 12, columns: int = 4
) -> Image8:
    """First and last frame of each accepted episode (decoded from the dataset's videos), side by side."""
    tiles = []
    for _, row in dataset.episodes.head(max_episodes).iterrows():
        k = int(row["episode_index"])
        frames = dataset.episode_frames(k, camera)
        lift = row.get("verdict.lift_height_m")  # an imported episode has no verdict
        last = "last" if lift is None or np.isnan(lift) else f"lift {lift * 100:.0f} cm"
        tiles.append(np.concatenate([_label(frames[0], f"ep {k}"), _label(frames[-1], last)], axis=1))
    return grid(tiles, columns)


def success_plot(attempts: Sequence[dict[str, Any]], path: Path) -> Path:
    """Where the grasp skill succeeds in shape space: ε1 against ε2 for every attempt, and the success rate
    against ε1 and against the smallest semi-axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e1 = np.array([a["shape"]["eps1"] for a in attempts])
    e2 = np.array([a["shape"]["eps2"] for a in attempts])
    thin = np.array([min(a["shape"]["a1"], a["shape"]["a2"]) * 100 for a in attempts])
    ok = np.array([a["success"] for a in attempts], dtype=bool)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    ax = axes[0]
    ax.scatter(e1[ok], e2[ok], c="tab:green", s=22, label=f"accepted ({ok.sum()})")
    ax.scatter(e1[~ok], e2[~ok], c="tab:red", marker="x", s=26, label=f"rejected ({(~ok).sum()})")
    ax.set(
        xlabel="ε1 (z profile: 0 boxy, 2 pointed)",
        ylabel="ε2 (cross-section)",
        xlim=(0, 2.05),
        ylim=(0, 2.05),
        title="grasp outcome by shape exponents",
    )
    ax.legend(loc="lower left", fontsize=8)
    for ax, values, label, edges in (
        (axes[1], e1, "ε1", np.linspace(0, 2, 6)),
        (axes[2], thin, "smallest semi-axis a1/a2 (cm)", np.linspace(2, 5, 7)),
    ):
        idx = np.clip(np.digitize(values, edges) - 1, 0, len(edges) - 2)
        rates = [ok[idx == b].mean() if np.any(idx == b) else np.nan for b in range(len(edges) - 1)]
        counts = [int(np.sum(idx == b)) for b in range(len(edges) - 1)]
        centres = 0.5 * (edges[:-1] + edges[1:])
        ax.bar(centres, rates, width=0.8 * (edges[1] - edges[0]), color="tab:blue")
        for x, r, n in zip(centres, rates, counts, strict=True):
            if n:
                ax.text(x, (r if r == r else 0) + 0.02, f"n={n}", ha="center", fontsize=8)
        ax.set(
            xlabel=label,
            ylabel="success rate",
            ylim=(0, 1.1),
            title=f"success rate by {label.split(' (')[0]}",
        )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
