"""Entry point of an admitter process: ``python -m services.api.admitter`` (settings from ``DEXFACTORY_*``).

It makes the jobs POST /jobs staged durable and queues them, and reconciles (``dexfactory.jobs.admission``).
Run one or more beside API processes started with ``DEXFACTORY_ADMIT_IN_API=false``: the API then spends its
time on requests alone.
"""

from __future__ import annotations

import logging
import os
import signal
from types import FrameType

from dexfactory.jobs.admission import Admitter
from dexfactory.jobs.queue import JobQueue
from dexfactory.settings import get_settings
from redis import Redis

#: Scheduling niceness of an admitter process: admission is background work, so on a shared host the API's
#: requests come first and a burst of POSTs waits in Redis while the admitter catches up.
NICENESS = 10


def main() -> None:
    os.nice(NICENESS)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    settings = get_settings()
    redis = Redis.from_url(settings.redis_url, socket_timeout=5, socket_connect_timeout=2)
    admitter = Admitter(redis, settings.open_store(), JobQueue(redis, settings), settings)

    def stop(signum: int, frame: FrameType | None) -> None:
        admitter.stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    logging.getLogger(__name__).info("admitting jobs staged in %s", settings.redis_url)
    admitter.run()


if __name__ == "__main__":
    main()
