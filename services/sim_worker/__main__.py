"""``python -m services.sim_worker [--burst] [--queue sim]``: a worker for shards and finalize steps."""

from dexfactory.jobs.queue import SIM_QUEUE

import services.sim_worker.tasks  # noqa: F401  (the simulator is imported before the first shard)
from services.sim_worker.context import worker_context
from services.worker import main

main(SIM_QUEUE, lambda: worker_context().warm_up())
