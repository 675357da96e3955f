"""``python -m services.bc_trainer [--burst]``: a worker for BC training on the ``bc`` queue."""

from dexfactory.jobs.queue import BC_QUEUE

import services.bc_trainer.worker  # torch is imported before the first task
from services.worker import main

main(BC_QUEUE, services.bc_trainer.worker.warm_up)
