"""The sim worker: an RQ worker on the ``sim`` queue that runs a job's shards and finalizes it. Importing the
package selects headless rendering first, whichever of its modules a process runs (``python -m
services.sim_worker``, or RQ importing its tasks)."""

import dexfactory.headless  # noqa: F401 - before anything imports mujoco
