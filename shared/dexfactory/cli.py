"""Command line: ``dexfactory demo`` (a few grasps and pictures) and ``dexfactory pictures``."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer
from tqdm import tqdm

from dexfactory.config import RenderConfig, SceneConfig, SimConfig
from dexfactory.distributions import ObjectDistribution, SkillDistribution
from dexfactory.sim.hand import HAND_VARIANTS

if TYPE_CHECKING:
    from dexfactory.sim.rollout import Episode

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="dexfactory: dexterous grasp demonstrations from superquadrics in MuJoCo.",
)


def _check_hand(hand: str) -> str:
    if hand not in HAND_VARIANTS:
        raise typer.BadParameter(f"{hand!r} is not a hand variant; choose one of: {', '.join(HAND_VARIANTS)}")
    return hand


@app.command()
def pictures(
    out: Annotated[Path, typer.Option(help="folder for the PNG files")] = Path("pictures"),
    size: Annotated[int, typer.Option(min=64, max=512, help="tile size, pixels")] = 192,
) -> None:
    """Write the superquadric contact sheet (ε2 swept from 0.1 to 2, one row per ε1)."""
    from dexfactory.pictures import save, shape_sweep

    path = save(shape_sweep(size=size), out / "superquadric_sweep.png")
    typer.echo(f"wrote {path}")


@app.command()
def demo(
    count: Annotated[int, typer.Option(min=1, max=1000, help="grasp attempts")] = 12,
    seed: Annotated[
        int, typer.Option(min=0, help="seed of shapes, approach directions and randomization")
    ] = 0,
    out: Annotated[Path, typer.Option(help="folder for pictures and the summary")] = Path("out/demo"),
    hand: Annotated[
        str, typer.Option(callback=_check_hand, help="shadow_hand or shadow_lite")
    ] = "shadow_hand",
    size: Annotated[int, typer.Option(min=32, max=512, help="camera image size, pixels")] = 160,
) -> None:
    """Grasp shapes drawn from the seed's p(φ) with p(z) = 80° ± 10° using the reference skill; print what
    happened and write pictures (shape sweep, frames of successful grasps)."""
    from dexfactory.pictures import grasp_strip, save, shape_sweep
    from dexfactory.sim.render import FrameRenderer
    from dexfactory.sim.rollout import rollout
    from dexfactory.sim.simulation import GraspSimulation

    config = SimConfig(scene=SceneConfig(hand=hand), render=RenderConfig(width=size, height=size))
    rng = np.random.default_rng(seed)
    shapes = ObjectDistribution().sample(rng, count)
    skills = SkillDistribution().sample(rng, count)
    sim = GraspSimulation(config)
    renderer = FrameRenderer(size, size)
    episodes: list[Episode] = []
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    for k in tqdm(range(count), desc="grasping", unit="episode"):
        ep = rollout(sim, shapes[k], skills[k], seed * 1_000_003 + k, renderer=renderer)
        rows.append(
            {
                "episode": k,
                "shape": ep.shape.to_dict(),
                "skill": ep.skill.to_dict(),
                "verdict": ep.verdict.to_dict(),
            }
        )
        if ep.success and len(episodes) < 4:
            episodes.append(ep)
        else:
            ep.frames.clear()
    wall = time.perf_counter() - start
    ok = sum(r["verdict"]["success"] for r in rows)
    out.mkdir(parents=True, exist_ok=True)
    for r in rows:
        v = r["verdict"]
        typer.echo(f"  #{r['episode']:3d} {'OK  ' if v['success'] else 'FAIL'} {v['reason']}")
    typer.echo(f"{ok}/{count} grasps succeeded ({100 * ok / count:.0f}%) in {wall:.1f} s with the {hand}")
    (out / "summary.json").write_text(
        json.dumps({"attempts": count, "successes": ok, "wall_s": wall, "episodes": rows}, indent=2)
    )
    typer.echo(f"wrote {save(shape_sweep(renderer=FrameRenderer(192, 192)), out / 'superquadric_sweep.png')}")
    if episodes:
        typer.echo(f"wrote {save(grasp_strip(episodes), out / 'grasp_strip.png')}")
    typer.echo(f"wrote {out / 'summary.json'}")


if __name__ == "__main__":
    app()
