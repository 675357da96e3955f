"""The RQ worker both worker services run: ``python -m services.sim_worker`` (queue ``sim``) and
``python -m services.rl_trainer`` (queue ``rl``).

An RQ ``SimpleWorker``: tasks run in the worker process itself rather than a forked child, so compiled
scenes, the OpenGL renderer and loaded policies stay warm from one shard to the next (a fork per task
would rebuild them and cannot share a GL context safely). Beside its tasks every worker runs the jobs'
recovery sweep on a thread (``dexfactory.jobs.lifecycle.Jobs.sweep``; one pass at a time over all workers).
"""

from __future__ import annotations

import argparse
import faulthandler
import logging
import signal
import threading
from collections.abc import Callable

from dexfactory.jobs.lifecycle import Jobs
from dexfactory.jobs.queue import JobQueue
from dexfactory.settings import get_settings
from redis import Redis
from rq import Queue, SimpleWorker
from rq.executions import Execution
from rq.job import Job

#: Seconds between RQ maintenance passes (RQ's default is 600); the sweep cleans up abandoned jobs sooner.
MAINTENANCE_INTERVAL_S = 30
#: Seconds a running job's heartbeat lasts: a killed worker's job counts as abandoned this long after, and
#: the next sweep hands it back to the queue.
HEARTBEAT_TTL_S = 10
#: Seconds between the heartbeats the worker sends while a job runs (well inside ``HEARTBEAT_TTL_S``).
HEARTBEAT_INTERVAL_S = 3
#: Seconds the command listener waits per poll: bounds how long a stopping worker waits for it.
PUBSUB_POLL_S = 1.0


class FactoryWorker(SimpleWorker):
    """RQ's SimpleWorker, with heartbeats while a job runs and a listener that stops promptly.

    A SimpleWorker has no monitoring loop to renew a running job's heartbeat, so RQ would give it the whole
    job timeout (an hour for a shard, a week for training) before a killed worker's job counts as
    abandoned. Here a thread of the worker renews it every ``HEARTBEAT_INTERVAL_S`` while the job runs,
    whatever the job does (rollouts, a long finalize, a shard's video encode and upload, PPO training on the
    ``rl`` queue), and the TTL is short: the job of a dead worker (the thread dies with it) is retried within
    ``HEARTBEAT_TTL_S`` + one sweep interval. A job that hangs is still bounded by its RQ timeout.
    """

    def get_heartbeat_ttl(self, job: Job, working_time: float = 0.0) -> int:
        return HEARTBEAT_TTL_S

    def perform_job(self, job: Job, queue: Queue, execution: Execution) -> bool:
        stop = threading.Event()
        beats = threading.Thread(
            target=self._beat_until, args=(stop, job, execution), name=f"heartbeat-{job.id}", daemon=True
        )
        beats.start()
        try:
            return super().perform_job(job, queue, execution)
        finally:
            stop.set()
            beats.join()

    def _beat_until(self, stop: threading.Event, job: Job, execution: Execution) -> None:
        while not stop.wait(HEARTBEAT_INTERVAL_S):
            try:
                self.maintain_heartbeats(job, execution)
            except Exception:  # a Redis hiccup: the next beat (or the job itself) will tell
                self.log.warning("Worker %s: heartbeat of job %s failed", self.name, job.id, exc_info=True)

    def subscribe(self) -> None:
        # RQ polls for worker commands every 60 s, and stopping a busy worker waits for that poll: 1 s.
        self.log.info("Worker %s: subscribing to channel %s", self.name, self.pubsub_channel_name)
        self.pubsub = self.connection.pubsub()
        self.pubsub.subscribe(**{self.pubsub_channel_name: self.handle_payload})
        self.pubsub_thread = self.pubsub.run_in_thread(  # type: ignore[assignment]
            sleep_time=PUBSUB_POLL_S, daemon=True, exception_handler=self._pubsub_exception_handler
        )


def _sweep_until(jobs: Jobs, stop: threading.Event) -> None:
    """The jobs' recovery sweep every ``sweep_interval_s`` until ``stop`` is set."""
    while not stop.wait(jobs.settings.sweep_interval_s):
        try:
            jobs.sweep()
        except Exception:  # Redis or the store down: the next pass tries again
            logging.getLogger(__name__).exception("sweep failed")


def main(queue: str, warm_up: Callable[[], None], argv: list[str] | None = None) -> None:
    """Serve ``queue`` (or ``--queue`` ones) until stopped; ``warm_up`` loads what the first task needs."""
    parser = argparse.ArgumentParser(description=f"dexfactory worker (RQ, queue {queue!r} by default)")
    parser.add_argument("--queue", action="append", dest="queues", help=f"queue(s) to serve (default {queue})")
    parser.add_argument("--burst", action="store_true", help="exit when the queues are empty")
    parser.add_argument("--name", default=None, help="worker name (default: RQ's)")
    args = parser.parse_args(argv)
    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 <pid>` prints every thread's stack to the log
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        warm_up()
    except Exception:  # the store may be down: the first task will say so; the worker still starts
        logging.getLogger(__name__).warning("warm-up failed", exc_info=True)
    settings = get_settings()
    redis = Redis.from_url(settings.redis_url)
    jobs = Jobs(redis, settings.open_store(), JobQueue(redis, settings), settings)
    stop = threading.Event()
    sweeper = threading.Thread(target=_sweep_until, args=(jobs, stop), name="sweep", daemon=True)
    sweeper.start()
    worker = FactoryWorker(
        args.queues or [queue], connection=redis, name=args.name, maintenance_interval=MAINTENANCE_INTERVAL_S
    )
    try:
        worker.work(burst=args.burst, logging_level="INFO")
    finally:
        stop.set()
