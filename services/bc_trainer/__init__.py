"""The bc worker: vision BC training (and closed-loop evaluation) for the ``bc`` queue. Importing the package
selects headless rendering first, whichever of its modules a process runs."""

import dexfactory.headless  # noqa: F401 - before anything imports mujoco
