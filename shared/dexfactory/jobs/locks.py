"""Redis locks held as long as their holder runs: renewed from a thread every third of their lifetime, so a
slow step (a store stall, a long sweep pass or merge) cannot let one lapse midway, while a holder that dies
frees it within one lifetime."""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from redis import Redis
from redis.exceptions import LockError, RedisError
from redis.lock import Lock

from dexfactory.jobs.redis_keys import transition_lock_key

log = logging.getLogger(__name__)

#: Seconds a job's transition lock lives without renewal (and how long a taker waits for it).
TRANSITION_LOCK_S = 30


@contextmanager
def renewed_lock(redis: Redis, name: str, ttl_s: float, *, wait_s: float) -> Iterator[bool]:
    """Hold the Redis lock ``name`` (lifetime ``ttl_s``, renewed while held); waits up to ``wait_s`` for it
    (0: not at all). Yields whether it was acquired; released on exit."""
    lock = redis.lock(
        name,
        timeout=ttl_s,
        blocking=wait_s > 0,
        blocking_timeout=wait_s if wait_s > 0 else None,
        thread_local=False,  # renewed from another thread than the holder's
    )
    if not lock.acquire():
        yield False
        return
    stop = threading.Event()
    renewer = threading.Thread(target=_renew, args=(lock, ttl_s, stop), name=f"renew {name}", daemon=True)
    renewer.start()
    try:
        yield True
    finally:
        stop.set()
        renewer.join()
        try:
            lock.release()
        except (LockError, RedisError):  # lapsed after all, or Redis is unreachable: it expires on its own
            log.warning("could not release lock %s", name, exc_info=True)


def _renew(lock: Lock, ttl_s: float, stop: threading.Event) -> None:
    while not stop.wait(ttl_s / 3):
        try:
            lock.reacquire()
        except RedisError:  # Redis unreachable: the holder's own calls fail too; the next renewal may work
            log.warning("could not renew lock %s", lock.name, exc_info=True)


@contextmanager
def transition_lock(redis: Redis, job_id: str) -> Iterator[None]:
    """The lock taken before deciding a queued job's fate: a cancel (API), the finalize step's claim
    (worker) and the sweep's recovery. Whoever gets it first decides; the others then find the record
    ended, or the finalizing marker. Raises ``LockError`` when it is not free within ``TRANSITION_LOCK_S``."""
    with renewed_lock(redis, transition_lock_key(job_id), TRANSITION_LOCK_S, wait_s=TRANSITION_LOCK_S) as held:
        if not held:
            raise LockError(f"job {job_id}: its transition lock was not free within {TRANSITION_LOCK_S} s")
        yield
