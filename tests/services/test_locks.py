"""Renewed Redis locks (real Redis): held as long as their holder runs, free once it is done."""

import threading
import time

import dexfactory.jobs.locks as locks
import pytest
from dexfactory.jobs.locks import renewed_lock, transition_lock
from redis import Redis
from redis.exceptions import LockError
from redis.lock import Lock

KEY = "dexfactory:lock:job:job-1"


def test_a_holder_longer_than_the_lock_ttl_keeps_it(redis_db: Redis, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(locks, "TRANSITION_LOCK_S", 0.6)
    renewals = threading.Semaphore(0)
    reacquire = Lock.reacquire

    def counted(self: Lock) -> bool:
        renewed = reacquire(self)
        renewals.release()
        return renewed

    monkeypatch.setattr(Lock, "reacquire", counted)
    with transition_lock(redis_db, "job-1"):
        for _ in range(4):  # a store stall past the lock's lifetime: each renewal keeps it
            assert renewals.acquire(timeout=10), "the lock was not renewed"
        assert redis_db.exists(KEY) and redis_db.pttl(KEY) > 0
        assert not redis_db.lock(KEY, timeout=1).acquire(blocking=False)  # nobody else gets it meanwhile
    assert not redis_db.exists(KEY)  # released at once, not left to expire


def test_a_lock_that_stays_taken_is_an_error(redis_db: Redis, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(locks, "TRANSITION_LOCK_S", 0.3)
    other = redis_db.lock(KEY, timeout=30)
    assert other.acquire()
    with pytest.raises(LockError, match="job-1"), transition_lock(redis_db, "job-1"):
        pass
    other.release()
    with transition_lock(redis_db, "job-1"):
        assert redis_db.exists(KEY)


def test_a_taken_lock_is_not_waited_for_without_wait(redis_db: Redis) -> None:
    with renewed_lock(redis_db, "dexfactory:lock:test", 30, wait_s=0) as held:
        assert held
        start = time.monotonic()
        with renewed_lock(redis_db, "dexfactory:lock:test", 30, wait_s=0) as again:
            assert not again
        assert time.monotonic() - start < 0.5
    with renewed_lock(redis_db, "dexfactory:lock:test", 30, wait_s=0) as after:
        assert after  # released on exit
    assert not redis_db.exists("dexfactory:lock:test")
