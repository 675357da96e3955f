"""``python -m services.rl_trainer [--burst]``: a worker for residual-policy training on the ``rl`` queue."""

from dexfactory.jobs.queue import RL_QUEUE

import services.rl_trainer.worker  # noqa: F401  (torch and the simulator are imported before the first task)
from services.worker import main

main(RL_QUEUE, lambda: None)
