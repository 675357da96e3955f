"""The RQ worker both worker services run: ``python -m services.sim_worker`` (queue ``sim``) and
``python -m services.rl_trainer`` (queue ``rl``).

An RQ ``SimpleWorker``: tasks run in the worker process itself rather than a forked child, so compiled
scenes, the OpenGL renderer and loaded policies stay warm from one shard to the next (a fork per task
would rebuild them and cannot share a GL context safely). Beside its tasks every worker runs the jobs'
recovery sweep on a thread (``dexfactory.jobs.lifecycle.Jobs.sweep``; one pass at a time over all workers).

Stopping (SIGTERM, as ``make down`` and ``docker stop`` send): the worker takes no new task, and the running
one ends at its next safe point rather than after the whole task: a shard after its current rollout, a
training at its next step (``stopping()``), handing itself back (``hand_back()``): it goes back to the queue
without using one of its retries, for another worker to run from the start. A second SIGTERM, or SIGKILL,
ends the worker at once; what it ran is then recovered as for a killed worker.

A training, BC run, evaluation or object import (``RUN_TASKS``) is recorded while it runs: a marker in the store
(``active-runs/<task id>``) and a key in Redis renewed with the heartbeat. The sweep fails the record of a
run whose worker died (marker without a live key), so no record stays ``running`` forever.
"""

from __future__ import annotations

import argparse
import faulthandler
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any, NoReturn

from dexfactory.bc.evaluation_record import EVALUATIONS
from dexfactory.bc.record import BC_RUNS
from dexfactory.jobs.lifecycle import Jobs, run_marker, run_marker_key
from dexfactory.jobs.queue import BC_TASK, EVALUATION_TASK, OBJECT_TASK, TRAIN_TASK, JobQueue
from dexfactory.jobs.redis_keys import HEARTBEAT_INTERVAL_S, HEARTBEAT_TTL_S, run_alive_key
from dexfactory.objects.record import OBJECTS
from dexfactory.rl.policy_record import POLICIES
from dexfactory.runs import RunKind
from dexfactory.settings import get_settings
from redis import Redis
from rq import Queue, SimpleWorker, get_current_job
from rq.executions import Execution
from rq.job import Job

from services.tasks import TASKS

#: Seconds between RQ maintenance passes (RQ's default is 600); the sweep cleans up abandoned jobs sooner.
MAINTENANCE_INTERVAL_S = 30
#: Seconds the command listener waits per poll: bounds how long a stopping worker waits for it.
PUBSUB_POLL_S = 1.0

#: The tasks that run one run each (its id the first argument), and the kind of run: what their
#: markers point the sweep to (the record to fail when the worker is lost).
RUN_TASKS: dict[str, RunKind[Any]] = {
    TASKS[TRAIN_TASK]: POLICIES,
    TASKS[BC_TASK]: BC_RUNS,
    TASKS[EVALUATION_TASK]: EVALUATIONS,
    TASKS[OBJECT_TASK]: OBJECTS,
}

_stopping = threading.Event()
_handed_back: set[str] = set()


class HandedBack(Exception):  # noqa: N818 - a signal, not an error
    """Raised by a task that stops early because its worker is stopping: its job goes back to the queue."""


def stopping() -> bool:
    """Whether this worker was asked to stop (SIGTERM/SIGINT): a long task hands itself back at its next
    safe point."""
    return _stopping.is_set()


def hand_back(why: str = "its worker is stopping") -> NoReturn:
    """Give the running task back to its queue (without using one of its retries) and leave it."""
    job = get_current_job()
    if job is not None:
        _handed_back.add(job.id)
    raise HandedBack(why)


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

    def request_stop(self, signum: int, frame: FrameType | None) -> None:
        _stopping.set()  # before RQ's handler, which raises StopRequested when idle
        super().request_stop(signum, frame)  # type: ignore[no-untyped-call]

    def perform_job(self, job: Job, queue: Queue, execution: Execution) -> bool:
        store = _run_store(job)
        if store is not None:
            self._mark_run(store, job)
        stop = threading.Event()
        beats = threading.Thread(
            target=self._beat_until, args=(stop, job, execution, store is not None), name=f"heartbeat-{job.id}",
            daemon=True,
        )  # fmt: skip
        beats.start()
        try:
            return super().perform_job(job, queue, execution)
        finally:
            stop.set()
            beats.join()
            if store is not None:  # the task ended its record itself (or handed it back)
                self._unmark_run(store, job)

    def handle_job_failure(
        self, job: Job, queue: Queue, started_job_registry: Any = None, exc_string: str = "",
        execution: Execution | None = None,
    ) -> None:  # fmt: skip
        if job.id in _handed_back:  # back on the queue for another worker, its retries as they were
            _handed_back.discard(job.id)
            job.retries_left = (job.retries_left or 0) + 1
            job.retry_intervals = None
            job.enqueue_at_front_on_retry = True  # next in line: it was running
            self.log.warning("Worker %s: stopping; job %s handed back to queue %s", self.name, job.id, queue.name)
        super().handle_job_failure(job, queue, started_job_registry, exc_string, execution)

    def _mark_run(self, store: Any, job: Job) -> None:
        run_id = str(job.args[0]) if job.args else job.id
        try:
            self.connection.set(run_alive_key(job.id), self.name, ex=HEARTBEAT_TTL_S)
            marker = run_marker(str(job.func_name), RUN_TASKS[str(job.func_name)], run_id, time.time())
            store.put_json(run_marker_key(job.id), marker)
        except Exception:  # the store or Redis failing: the task itself will say so
            self.log.warning("Worker %s: could not mark run %s active", self.name, job.id, exc_info=True)

    def _unmark_run(self, store: Any, job: Job) -> None:
        try:
            store.delete(run_marker_key(job.id))
            self.connection.delete(run_alive_key(job.id))
        except Exception:  # the sweep retires a leftover marker of an ended record
            self.log.warning("Worker %s: could not clear run marker %s", self.name, job.id, exc_info=True)

    def _beat_until(self, stop: threading.Event, job: Job, execution: Execution, run: bool = False) -> None:
        while not stop.wait(HEARTBEAT_INTERVAL_S):
            try:
                self.maintain_heartbeats(job, execution)
                if run:
                    self.connection.set(run_alive_key(job.id), self.name, ex=HEARTBEAT_TTL_S)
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


_run_stores: dict[str, Any] = {}


def _run_store(job: Job) -> Any:
    """The object store a run task's marker goes to (None for other tasks: shards and finalize steps)."""
    if job.func_name not in RUN_TASKS:
        return None
    settings = get_settings()
    if settings.store_uri not in _run_stores:
        _run_stores[settings.store_uri] = settings.open_store()
    return _run_stores[settings.store_uri]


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
    jobs = Jobs(redis, settings.open_store(), JobQueue(redis, settings, TASKS), settings)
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
    # Stopped cleanly, everything written: skip the interpreter's teardown of the simulator, renderer and
    # torch (seconds on a loaded machine, which would eat into `make down`'s SIGTERM grace).
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
