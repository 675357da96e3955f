"""Simulation benchmark: generation yield of the reference skill and of the shipped residual on the same
slots, speed, overhead over a bare loop, and a peer comparison.

    python bench/sim.py [--episodes 200] [--seed 0] [--hand shadow_hand] [--policy auto] [--render/--no-render]
                        [--size 128] [--no-peer]

Each slot (shape, approach, seed) drawn from the seed's p(φ) and p(z) is attempted once by the reference
skill and once with the residual a generation job of this hand gets (``--policy auto``: the shipped one for
the hand, if it beat the reference), under the jobs' own conditions (randomization, physics, success filter
with its shake). Prints a human summary, then one JSON line. Everything runs in one process on one core,
except the peer (Gymnasium-Robotics HandManipulateBlock), which needs mujoco 3.3.7 and runs in its own venv
(``.venv-peer``, created on first use).
"""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
from dexfactory.config import RenderConfig, SceneConfig, SimConfig
from dexfactory.distributions import ObjectDistribution, SkillDistribution
from dexfactory.rl.checkpoints import SB3ResidualPolicy, load_policy
from dexfactory.rl.policy_record import REFERENCE, default_policy_for
from dexfactory.sim.hand import HAND_VARIANTS
from dexfactory.sim.observation import privileged_state
from dexfactory.sim.render import FrameRenderer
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


def bare_loop(sim: TracedSimulation, renderer: FrameRenderer | None, cameras: tuple[str, ...]) -> float:
    """Wall time of the same mj_step calls and renders with nothing else (replayed controls)."""
    assert sim.scene is not None and sim.settle_state is not None and sim.start_state is not None
    m = sim.scene.model
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    cam_ids = [sim.scene.index.cameras[c] for c in cameras]
    start = time.perf_counter()
    mujoco.mj_setState(m, d, sim.settle_state, spec)
    mujoco.mj_step(m, d, nstep=sim.settle_steps)
    mujoco.mj_setState(m, d, sim.start_state, spec)
    updates = sim.wrist_updates()
    for k, (pos, quat, ctrl, recorded) in enumerate(sim.commands):
        if renderer is not None and recorded and k % len(updates) == 0:
            for cam in cam_ids:
                renderer.render(m, d, cam)
        d.mocap_pos[:] = pos
        d.mocap_quat[:] = quat
        d.ctrl[:] = ctrl
        mujoco.mj_step(m, d, nstep=updates[k % len(updates)])
    return time.perf_counter() - start


def residual_yield(
    policy_id: str,
    config: SimConfig,
    shapes: list,  # type: ignore[type-arg]
    skills: list,  # type: ignore[type-arg]
    seed: int,
    renderer: FrameRenderer | None,
    theirs: list[bool],
) -> dict[str, object]:
    """One attempt per slot with the residual (the reference's slots and seeds): yield, what it fixed and
    lost against the reference (``theirs``: its verdicts on the same slots), accepted per core-minute. No
    figures when the policy is the reference itself."""
    if policy_id == REFERENCE:
        return {"residual_policy": None}
    grasp = GraspSkill(*_policy_and_bounds(policy_id))
    sim = GraspSimulation(config)
    ours, wall = [], 0.0
    for k, (shape, skill) in enumerate(zip(shapes, skills, strict=True)):
        start = time.perf_counter()
        ours.append(rollout(sim, shape, skill, seed * 1_000_003 + k, grasp_skill=grasp, renderer=renderer).success)
        wall += time.perf_counter() - start
    return {
        "residual_policy": policy_id,
        "residual_success_rate": sum(ours) / len(ours),
        "residual_fixed": sum(o and not t for o, t in zip(ours, theirs, strict=True)),
        "residual_lost": sum(t and not o for o, t in zip(ours, theirs, strict=True)),
        "residual_accepted_per_core_min": sum(ours) / (wall / 60.0),
    }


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
    config = SimConfig(timing=SkillTiming(control_hz=1.0 / (timestep * substeps)), render=RenderConfig(enabled=False))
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--render", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--bare-every", type=int, default=4, help="time the bare loop on every k-th episode")
    parser.add_argument("--peer", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--hand", choices=HAND_VARIANTS, default="shadow_hand")
    parser.add_argument("--policy", default="auto", help="residual beside the reference: auto, or a shipped id")
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    shapes = ObjectDistribution().sample(rng, args.episodes)
    skills = SkillDistribution().sample(rng, args.episodes)
    config = SimConfig(
        scene=SceneConfig(hand=args.hand), render=RenderConfig(enabled=args.render, width=args.size, height=args.size)
    )
    renderer = FrameRenderer(args.size, args.size) if args.render else None
    sim = TracedSimulation(config)
    policy_id = default_policy_for(args.hand, config.timing) if args.policy == "auto" else args.policy

    walls, bares, failures = [], [], []
    reference_ok: list[bool] = []
    accepted = 0
    total_wall = 0.0
    for k in range(args.episodes):
        start = time.perf_counter()
        ep = rollout(sim, shapes[k], skills[k], args.seed * 1_000_003 + k, renderer=renderer)
        wall = time.perf_counter() - start
        total_wall += wall
        accepted += ep.success
        reference_ok.append(ep.success)
        if not ep.success:
            failures.append((shapes[k], ep.verdict.reason))
        # Compare like with like: the scene is compiled now, so time the episode again warm.
        if k % args.bare_every == 0:
            start = time.perf_counter()
            rollout(sim, shapes[k], skills[k], args.seed * 1_000_003 + k, renderer=renderer)
            walls.append(time.perf_counter() - start)
            bares.append(bare_loop(sim, renderer, config.render.cameras if args.render else ()))
        if (k + 1) % 20 == 0:
            print(f"  {k + 1}/{args.episodes} episodes, {accepted} accepted", flush=True)

    residual = residual_yield(policy_id, config, shapes, skills, args.seed, renderer, reference_ok)

    raw = raw_steps_per_s(sim)
    fps = render_fps(sim, renderer) if renderer is not None else None
    ours = our_control_steps_per_s(shapes, skills, substeps=20)
    peer = peer_steps_per_s() if args.peer else None

    result = {
        "episodes": args.episodes,
        "hand": args.hand,
        "reference_success_rate": accepted / args.episodes,
        **residual,
        "raw_steps_per_s": raw,
        "episode_wall_s_median": statistics.median(walls),
        "bare_loop_wall_s_median": statistics.median(bares),
        "overhead_ratio": statistics.median(w / b for w, b in zip(walls, bares, strict=True)),
        "render_fps": fps,
        "image_size": args.size if args.render else None,
        "accepted_per_core_min": accepted / (total_wall / 60.0),
        "our_steps_per_s": ours,
        "peer_steps_per_s": peer["peer_steps_per_s"] if peer else None,
        "vs_peer_ratio": ours / peer["peer_steps_per_s"] if peer else None,
        "substeps_per_control_step": 20,
    }
    eps1 = [s.eps1 for s, _ in failures]
    thin = sum(min(s.a1, s.a2) < 0.025 for s, _ in failures)
    print(f"reference skill: {accepted}/{args.episodes} accepted ({100 * accepted / args.episodes:.1f}%)")
    if failures:
        print(f"  failures: {len(failures)}, median eps1 {statistics.median(eps1):.2f}, {thin} thin")
    ep_s, bare_s = result["episode_wall_s_median"], result["bare_loop_wall_s_median"]
    print(f"episode {ep_s:.3f} s vs bare loop {bare_s:.3f} s (overhead x{result['overhead_ratio']:.2f})")
    print(f"raw {raw:,.0f} mj_step/s; render {fps or 0:.0f} fps")
    print(f"{result['accepted_per_core_min']:.1f} accepted episodes per core-minute")
    if residual["residual_policy"] is not None:
        print(
            f"residual {residual['residual_policy']}: {residual['residual_success_rate']:.1%} on the same slots "
            f"({residual['residual_fixed']} fixed, {residual['residual_lost']} lost), "
            f"{residual['residual_accepted_per_core_min']:.1f} accepted per core-minute"
        )
    if peer:
        print(
            f"ours {ours:.0f} vs peer {peer['peer_steps_per_s']:.0f} control steps/s at 20 substeps"
            f" (x{result['vs_peer_ratio']:.2f})"
        )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
