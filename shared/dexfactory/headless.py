"""Headless rendering unless the user chose a backend: MuJoCo picks its OpenGL backend once, when ``mujoco`` is
first imported, so every entry point (the CLI, the services, the benchmarks) imports this module before
anything that imports mujoco. EGL renders offscreen, without a display."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
