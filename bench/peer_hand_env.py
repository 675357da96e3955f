"""Peer measurement, run inside its own venv (mujoco 3.3.7 + gymnasium-robotics 1.4.2, see bench/sim.py):
control steps per second of Gymnasium-Robotics' HandManipulateBlock (the OpenAI Shadow Hand), random
actions, one core. Prints one JSON line.
"""

import json
import sys
import time

import gymnasium as gym
import gymnasium_robotics

gym.register_envs(gymnasium_robotics)

steps = int(sys.argv[1]) if len(sys.argv) > 1 else 3000
env = gym.make("HandManipulateBlock-v1")
env.reset(seed=0)
env.action_space.seed(0)
frame_skip = env.unwrapped.n_substeps if hasattr(env.unwrapped, "n_substeps") else 20
env.step(env.action_space.sample())
start = time.perf_counter()
for k in range(steps):
    _, _, terminated, truncated, _ = env.step(env.action_space.sample())
    if terminated or truncated:
        env.reset(seed=k)
wall = time.perf_counter() - start
print(
    json.dumps(
        {
            "peer_steps_per_s": steps / wall,
            "peer_substeps": frame_skip,
            "peer_timestep_s": float(env.unwrapped.model.opt.timestep),  # type: ignore[attr-defined]
        }
    )
)
