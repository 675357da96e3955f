"""Simulation benchmark: generation yield and cost of the reference skill and of the shipped residual on the
same slots, against a baseline revision in the same run, with the guard that physics changes must pass.

    python bench/sim.py [--episodes 200] [--seed 0] [--hand shadow_hand] [--policy auto] [--render/--no-render]
                        [--size 128] [--baseline REV] [--scene JSON] [--multisamples N] [--no-peer]

Each slot (shape, approach, seed) drawn from the seed's p(φ) and p(z) is attempted once by the reference
skill and once with the residual a generation job of this hand gets (``--policy auto``: the shipped one for
the hand, if it beat the reference), under the jobs' own conditions (randomization, physics, success filter
with its shake, frames rendered for what a job keeps). That loop runs in a process of its own, one core,
for this tree and, with ``--baseline REV``, for that revision checked out beside it (a git worktree), the
two side by side on two cores so that both see the same machine: the ratio of accepted demonstrations per
core-minute and the guard (success and verdict reasons of both skills on the same slots, before and after)
come from the same run; ``--scene`` and ``--multisamples`` try settings on this tree against the
baseline's defaults. This tree's episodes are then timed again
against a bare replay of their physics steps and of their renders, and beside Gymnasium-Robotics'
HandManipulateBlock, which needs mujoco 3.3.7 and runs in its own venv (``.venv-peer``, created on first
use). Prints a human summary, then one JSON line.
"""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
import argparse
import contextlib
import inspect
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import mujoco
import numpy as np
from dexfactory.config import RenderConfig, SceneConfig, SimConfig
from dexfactory.distributions import ObjectDistribution, SkillDistribution
from dexfactory.rl.checkpoints import SB3ResidualPolicy, load_policy
from dexfactory.rl.policy_record import REFERENCE, default_policy_for
from dexfactory.sim.hand import HAND_VARIANTS
from dexfactory.sim.observation import privileged_state
from dexfactory.sim.render import FrameRenderer, renderer_for
from dexfactory.sim.rollout import rollout
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.grasp_skill import GraspSkill
from dexfactory.skill.params import ResidualBounds
from dexfactory.skill.reference_trajectory import HandPose
from dexfactory.skill.timing import SkillTiming

ROOT = Path(__file__).resolve().parents[1]
PEER_VENV = ROOT / ".venv-peer"
PEER_PACKAGES = ("mujoco==3.3.7", "gymnasium-robotics==1.4.2")


class TracedSimulation(GraspSimulation):
    """Records what the physics was asked to do, so a bare loop can replay exactly the same steps."""

    def reset(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        self.commands: list[tuple[np.ndarray, np.ndarray, np.ndarray, bool]] = []
        self._recorded = True
        self.settle_state: np.ndarray | None = None
        self.start_state: np.ndarray | None = None
        return super().reset(*args, **kwargs)

    def _state(self) -> np.ndarray:
        assert self.scene is not None and self.data is not None
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.zeros(mujoco.mj_stateSize(self.scene.model, spec))
        mujoco.mj_getState(self.scene.model, self.data, state, spec)
        return state

    def _settle(self) -> None:
        assert self.scene is not None and self.data is not None
        m, d = self.scene.model, self.data
        self.settle_state = self._state()
        t0 = d.time
        super()._settle()
        self.settle_steps = round((d.time - t0) / m.opt.timestep)

    def step(self, command: HandPose) -> None:
        if self.start_state is None:
            self.start_state = self._state()  # after the hand was put at the pre-grasp pose
        assert self.trajectory is not None
        self._recorded = self.t < len(self.trajectory)  # the shake after the episode renders nothing
        super().step(command)

    def _set_wrist(self, R: np.ndarray, p: np.ndarray, *, teleport: bool) -> None:
        super()._set_wrist(R, p, teleport=teleport)
        if not teleport:  # one wrist-target update inside a control step: replay it as it was
            assert self.data is not None
            d = self.data
            self.commands.append((d.mocap_pos.copy(), d.mocap_quat.copy(), d.ctrl.copy(), self._recorded))


def bare_loop(sim: TracedSimulation, renderer: FrameRenderer | None, cameras: tuple[str, ...]) -> dict[str, float]:
    """Wall time of the same mj_step calls and renders with nothing else (replayed controls): in all, of the
    physics and of the renders."""
    assert sim.scene is not None and sim.settle_state is not None and sim.start_state is not None
    m = sim.scene.model
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    cam_ids = [sim.scene.index.cameras[c] for c in cameras]
    physics = render = 0.0
    start = time.perf_counter()
    mujoco.mj_setState(m, d, sim.settle_state, spec)
    mujoco.mj_step(m, d, nstep=sim.settle_steps)
    mujoco.mj_setState(m, d, sim.start_state, spec)
    physics += time.perf_counter() - start
    updates = sim.wrist_updates()
    for k, (pos, quat, ctrl, recorded) in enumerate(sim.commands):
        if renderer is not None and recorded and k % len(updates) == 0:
            t = time.perf_counter()
            for cam in cam_ids:
                renderer.render(m, d, cam)
            render += time.perf_counter() - t
        t = time.perf_counter()
        d.mocap_pos[:] = pos
        d.mocap_quat[:] = quat
        d.ctrl[:] = ctrl
        mujoco.mj_step(m, d, nstep=updates[k % len(updates)])
        physics += time.perf_counter() - t
    return {"wall_s": time.perf_counter() - start, "physics_s": physics, "render_s": render}


def slots(args: argparse.Namespace) -> tuple[list, list, list[int]]:  # type: ignore[type-arg]
    """The benchmark's slots: shapes from the seed's p(φ), approaches from its p(z), episode seeds."""
    rng = np.random.default_rng(args.seed)
    shapes = ObjectDistribution().sample(rng, args.episodes)
    skills = SkillDistribution().sample(rng, args.episodes)
    return shapes, skills, [args.seed * 1_000_003 + k for k in range(args.episodes)]


def sim_config(args: argparse.Namespace) -> SimConfig:
    """The jobs' conditions for this hand and image size, with this tree's ``--scene`` and ``--multisamples``
    (a baseline runs its own defaults)."""
    antialias = {} if args.multisamples is None else {"multisamples": args.multisamples}
    render = RenderConfig(enabled=args.render, width=args.size, height=args.size, **antialias)
    return SimConfig(scene=SceneConfig(hand=args.hand, **json.loads(args.scene)), render=render)


def chosen_policy(args: argparse.Namespace, config: SimConfig) -> str:
    return default_policy_for(args.hand, config.timing) if args.policy == "auto" else str(args.policy)


def generation_loop(args: argparse.Namespace) -> dict[str, object]:
    """One attempt per slot by the reference skill and by the residual, as a generation job runs them, with
    the code on ``sys.path`` (this tree's or the baseline's): per slot success and verdict reason, and the
    wall time of each skill's attempts."""
    config = sim_config(args)
    renderer = renderer_for(config.render)
    policy_id = chosen_policy(args, config)
    # A job renders no rejected attempt it does not keep; a revision from before that renders every one.
    job_like = {"render_rejected": False} if "render_rejected" in inspect.signature(rollout).parameters else {}
    shapes, skills, seeds = slots(args)
    arms: dict[str, GraspSkill] = {"reference": GraspSkill()}
    if policy_id != REFERENCE:
        arms["residual"] = GraspSkill(*_policy_and_bounds(policy_id))
    out: dict[str, object] = {"policy": policy_id}
    for arm, grasp in arms.items():
        sim = GraspSimulation(config)
        success, reasons, wall = [], [], 0.0
        for k in range(args.episodes):
            start = time.perf_counter()
            ep = rollout(sim, shapes[k], skills[k], seeds[k], grasp_skill=grasp, renderer=renderer, **job_like)
            wall += time.perf_counter() - start
            success.append(bool(ep.success))
            reasons.append(ep.verdict.reason)
            if (k + 1) % 50 == 0:
                print(f"  {arm}: {k + 1}/{args.episodes}, {sum(success)} accepted", file=sys.stderr, flush=True)
        out[arm] = {"success": success, "reasons": reasons, "wall_s": wall}
    return out


def start_loop(tree: Path, args: argparse.Namespace, *, settings: bool) -> subprocess.Popen[str]:
    """``generation_loop`` in a process of its own on the code of ``tree`` (one core); ``settings``: with
    ``--scene`` and ``--multisamples`` (this tree), or with the tree's defaults (a baseline)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(str(tree / p) for p in ("shared", "sdk", ".")))
    options = [f"--episodes={args.episodes}", f"--seed={args.seed}", f"--hand={args.hand}", f"--size={args.size}",
               f"--policy={args.policy}", "--render" if args.render else "--no-render"]  # fmt: skip
    if settings:
        options.append(f"--scene={args.scene}")
        if args.multisamples is not None:
            options.append(f"--multisamples={args.multisamples}")
    command = [sys.executable, str(Path(__file__).resolve()), "--loop", *options]
    return subprocess.Popen(command, env=env, cwd=tree, stdout=subprocess.PIPE, text=True)


def finish_loop(proc: subprocess.Popen[str]) -> dict[str, object]:
    out, _ = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"the generation loop failed ({proc.returncode}): {proc.args!r}")
    result: dict[str, object] = json.loads(out.strip().splitlines()[-1])
    return result


@contextlib.contextmanager
def checked_out(rev: str) -> Iterator[Path]:
    """Revision ``rev`` in a git worktree beside this tree, for the run."""
    with tempfile.TemporaryDirectory(prefix="dexfactory-baseline-") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), rev], check=True)
        try:
            yield tree
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=True)


def reason_kind(reason: str) -> str:
    """A verdict reason without its measurements ("slipped 2.8 cm in the palm" → "slipped # cm in the palm")."""
    return re.sub(r"-?\d+(\.\d+)?", "#", re.sub(r"\s*\(.*?\)", "", reason))


def guard(before: dict[str, object], after: dict[str, object], limit_points: float = 2.0) -> dict[str, object]:
    """Each skill's same-slot success and verdict-reason shares before (the baseline) and after (this
    tree); ``holds`` when no success rate and no reason's share moved by more than ``limit_points``."""
    out: dict[str, object] = {}
    worst = 0.0
    for arm in ("reference", "residual"):
        if arm not in before or arm not in after:
            continue
        b, a = before[arm], after[arm]
        assert isinstance(b, dict) and isinstance(a, dict)
        n = len(a["success"])
        shares = {
            side: {k: 100.0 * v / n for k, v in Counter(map(reason_kind, run["reasons"])).items()}
            for side, run in (("before", b), ("after", a))
        }
        kinds = sorted(set(shares["before"]) | set(shares["after"]))
        reasons = {k: [shares["before"].get(k, 0.0), shares["after"].get(k, 0.0)] for k in kinds}
        rate_before, rate_after = sum(b["success"]) / n, sum(a["success"]) / n
        worst = max(worst, abs(rate_after - rate_before) * 100, *(abs(x - y) for x, y in reasons.values()))
        out[arm] = {"success_before": rate_before, "success_after": rate_after, "reason_share_points": reasons,
                    "changed_slots": sum(x != y for x, y in zip(b["success"], a["success"], strict=True))}  # fmt: skip
    out["largest_shift_points"] = worst
    out["holds"] = worst <= limit_points + 1e-9  # shares are whole slots: 2 of 100 is 2 points, not more
    return out


def accepted_per_core_min(run: dict[str, object], arm: str) -> float:
    result = run[arm]
    assert isinstance(result, dict)
    return float(sum(result["success"]) / (result["wall_s"] / 60.0))


def _policy_and_bounds(policy_id: str) -> tuple[SB3ResidualPolicy, ResidualBounds]:
    policy = load_policy(None, policy_id)
    assert policy is not None and policy.training is not None
    return policy, policy.training.bounds


def raw_steps_per_s(sim: GraspSimulation, seconds: float = 2.0) -> float:
    """Bare mj_step throughput on a scene (hand at its pre-grasp pose, object on the table)."""
    assert sim.scene is not None
    m = sim.scene.model
    d = mujoco.MjData(m)
    mujoco.mj_copyData(d, m, sim.data)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        mujoco.mj_step(m, d, nstep=500)
        n += 500
    return n / (time.perf_counter() - start)


def render_fps(sim: GraspSimulation, renderer: FrameRenderer, frames: int = 100) -> float:
    assert sim.scene is not None and sim.data is not None
    cam = sim.scene.index.cameras["left"]
    renderer.render(sim.scene.model, sim.data, cam)
    start = time.perf_counter()
    for _ in range(frames):
        renderer.render(sim.scene.model, sim.data, cam)
    return frames / (time.perf_counter() - start)


def our_control_steps_per_s(shapes: list, skills: list, substeps: int, episodes: int = 20) -> float:  # type: ignore[type-arg]
    """Control steps per second of our environment with the peer's physics steps per control step:
    reference command, physics, privileged observation and contact reading each step, no images."""
    timestep = 0.002
    config = SimConfig(
        scene=SceneConfig(timestep_s=timestep),
        timing=SkillTiming(control_hz=1.0 / (timestep * substeps)),
        render=RenderConfig(enabled=False),
    )
    sim = GraspSimulation(config)
    episodes = min(episodes, len(shapes))
    for k in range(episodes):  # compile the scenes outside the timing, as the peer's env is built once
        sim.load(shapes[k])
    steps, start = 0, time.perf_counter()
    for k in range(episodes):
        traj = sim.reset(shapes[k], skills[k], np.random.default_rng(k))
        for t in range(len(traj)):
            sim.step(traj(t))
            privileged_state(sim, sim.contacts())
            steps += 1
    return steps / (time.perf_counter() - start)


def peer_steps_per_s(steps: int = 3000) -> dict[str, float] | None:
    python = PEER_VENV / "bin" / "python"
    if not python.exists():
        print(f"creating {PEER_VENV} for the peer ({', '.join(PEER_PACKAGES)}) ...", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(PEER_VENV)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", *PEER_PACKAGES], check=True)
    out = subprocess.run(
        [str(python), str(ROOT / "bench" / "peer_hand_env.py"), str(steps)],
        check=True,
        capture_output=True,
        text=True,
    )
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def timed_against_bare(args: argparse.Namespace) -> dict[str, float | None]:
    """Every ``--bare-every``-th slot's reference episode (scene compiled, every frame rendered) against a
    bare replay of its physics steps and renders; raw mj_step rate and render rate on the last scene."""
    config = sim_config(args)
    renderer = renderer_for(config.render)
    cameras = config.render.cameras if args.render else ()
    sim = TracedSimulation(config)
    shapes, skills, seeds = slots(args)
    walls, bares, physics, renders = [], [], [], []
    for k in range(0, args.episodes, args.bare_every):
        rollout(sim, shapes[k], skills[k], seeds[k], renderer=renderer)  # compiles the scene
        start = time.perf_counter()
        rollout(sim, shapes[k], skills[k], seeds[k], renderer=renderer)
        walls.append(time.perf_counter() - start)
        bare = bare_loop(sim, renderer, cameras)
        bares.append(bare["wall_s"])
        physics.append(bare["physics_s"])
        renders.append(bare["render_s"])
    return {
        "episode_wall_s_median": statistics.median(walls),
        "bare_loop_wall_s_median": statistics.median(bares),
        "overhead_ratio": statistics.median(w / b for w, b in zip(walls, bares, strict=True)),
        "physics_s_per_episode": statistics.median(physics),
        "render_s_per_episode": statistics.median(renders) if renderer is not None else None,
        "raw_steps_per_s": raw_steps_per_s(sim),
        "render_fps": render_fps(sim, renderer) if renderer is not None else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--render", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--bare-every", type=int, default=4, help="time the bare loop on every k-th slot")
    parser.add_argument("--peer", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--hand", choices=HAND_VARIANTS, default="shadow_hand")
    parser.add_argument("--policy", default="auto", help="residual beside the reference: auto, or a shipped id")
    parser.add_argument("--baseline", metavar="REV", help="also run this git revision's loop, in the same run")
    parser.add_argument("--scene", default="{}", help="scene settings for this tree, e.g. '{\"timestep_s\": 0.004}'")
    parser.add_argument("--multisamples", type=int, choices=(0, 2, 4, 8), help="anti-aliasing for this tree")
    parser.add_argument("--loop", action="store_true", help=argparse.SUPPRESS)  # start_loop's child process
    args = parser.parse_args()
    if args.loop:
        print(json.dumps(generation_loop(args)))
        return

    before = None
    print(f"{args.episodes} slots, this tree{' beside ' + args.baseline if args.baseline else ''} ...", flush=True)
    if args.baseline:
        with checked_out(args.baseline) as tree:
            # Side by side, a core each: a shared machine's speed drifts, and both loops see the same drift.
            loops = [start_loop(tree, args, settings=False), start_loop(ROOT, args, settings=True)]
            try:
                before, after = (finish_loop(proc) for proc in loops)
            finally:  # one failed: the other is not left running
                for proc in loops:
                    if proc.poll() is None:
                        proc.kill()
    else:
        after = finish_loop(start_loop(ROOT, args, settings=True))
    timed = timed_against_bare(args)
    shapes, skills, _ = slots(args)
    ours = our_control_steps_per_s(shapes, skills, substeps=20)
    peer = peer_steps_per_s() if args.peer else None

    ref = after["reference"]
    assert isinstance(ref, dict)
    n = args.episodes
    result: dict[str, object] = {
        "episodes": n,
        "hand": args.hand,
        "image_size": args.size if args.render else None,
        "settings": {"scene": json.loads(args.scene), "multisamples": args.multisamples},
        "reference_success_rate": sum(ref["success"]) / n,
        "accepted_per_core_min": accepted_per_core_min(after, "reference"),
        "residual_policy": after["policy"] if "residual" in after else None,
    }
    arm = "reference"
    if "residual" in after:
        res = after["residual"]
        assert isinstance(res, dict)
        pairs = list(zip(res["success"], ref["success"], strict=True))
        result |= {
            "residual_success_rate": sum(res["success"]) / n,
            "residual_fixed": sum(o and not t for o, t in pairs),
            "residual_lost": sum(t and not o for o, t in pairs),
            "residual_accepted_per_core_min": accepted_per_core_min(after, "residual"),
        }
        arm = "residual"
    if before is not None:
        result |= {
            "baseline": args.baseline,
            "baseline_accepted_per_core_min": accepted_per_core_min(before, arm),
            "baseline_ratio": accepted_per_core_min(after, arm) / accepted_per_core_min(before, arm),
            "guard": guard(before, after),
        }
    result |= timed | {
        "our_steps_per_s": ours,
        "peer_steps_per_s": peer["peer_steps_per_s"] if peer else None,
        "vs_peer_ratio": ours / peer["peer_steps_per_s"] if peer else None,
        "substeps_per_control_step": 20,
    }

    print(f"reference skill: {sum(ref['success'])}/{n} accepted, {result['accepted_per_core_min']:.1f} per core-minute")
    if "residual" in after:
        print(
            f"residual {result['residual_policy']}: {result['residual_success_rate']:.1%} on the same slots "
            f"({result['residual_fixed']} fixed, {result['residual_lost']} lost), "
            f"{result['residual_accepted_per_core_min']:.1f} accepted per core-minute"
        )
    if before is not None:
        g = result["guard"]
        assert isinstance(g, dict)
        print(
            f"against {args.baseline}: x{result['baseline_ratio']:.2f} accepted per core-minute ({arm}); guard "
            f"{'holds' if g['holds'] else 'FAILS'} (largest shift {g['largest_shift_points']:.1f} points)"
        )
    print(
        f"episode {timed['episode_wall_s_median']:.3f} s vs bare loop {timed['bare_loop_wall_s_median']:.3f} s "
        f"(overhead x{timed['overhead_ratio']:.2f}): physics {timed['physics_s_per_episode']:.3f} s, "
        f"renders {timed['render_s_per_episode'] or 0:.3f} s"
    )
    print(f"raw {timed['raw_steps_per_s']:,.0f} mj_step/s; render {timed['render_fps'] or 0:.0f} fps")
    if peer:
        print(
            f"ours {ours:.0f} vs peer {peer['peer_steps_per_s']:.0f} control steps/s at 20 substeps"
            f" (x{result['vs_peer_ratio']:.2f})"
        )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
