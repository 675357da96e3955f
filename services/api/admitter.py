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

#: Niceness of an admitter process where the idle scheduling class is not available.
NICENESS = 10


def lower_priority() -> str:
    """Run this process (each of its threads, and those it starts later) as background work: on a shared
    host the API's requests come first and a burst of POSTs waits in Redis while the admitter catches up.
    Returns what it set, for the log.

    Linux's ``SCHED_IDLE`` class, where it can: a normal process that wakes takes the CPU from it at once,
    which nice 10 did not buy. Measured with bench/pipeline's stack on 2 shared cores, rounds of 640 POSTs
    at 32 clients alternating in one run: p99 30.0 ms (median of 5 rounds) against 41.5 at nice 10; nice 19
    was no better than nice 10. It still gets the CPU a busy host leaves: with four processes spinning on
    the 2 cores a job was admitted in 32 ms median, 86 ms at most (nice 10: 25 and 35). An unprivileged
    process may always lower its own class, so this needs no capability.
    """
    try:
        for thread_id in os.listdir("/proc/self/task"):  # the class is per thread: imports may have started some
            try:
                os.sched_setscheduler(int(thread_id), os.SCHED_IDLE, os.sched_param(0))
            except ProcessLookupError:  # the thread ended since the listing: nothing to lower
                continue
        return "SCHED_IDLE"
    except (AttributeError, OSError):  # not Linux
        os.nice(NICENESS)
        return f"nice {NICENESS}"


def main() -> None:
    priority = lower_priority()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    settings = get_settings()
    redis = Redis.from_url(settings.redis_url, socket_timeout=5, socket_connect_timeout=2)
    admitter = Admitter(redis, settings.open_store(), JobQueue(redis, settings), settings)

    def stop(signum: int, frame: FrameType | None) -> None:
        admitter.stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    logging.getLogger(__name__).info("admitting jobs staged in %s (CPU priority: %s)", settings.redis_url, priority)
    admitter.run()


if __name__ == "__main__":
    main()
