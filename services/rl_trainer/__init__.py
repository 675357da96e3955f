"""The rl worker: residual PPO training for the ``rl`` queue. Importing the package selects headless rendering
first, whichever of its modules a process runs."""

import dexfactory.headless  # noqa: F401 - before anything imports mujoco
