"""Per-tenant quotas: what one tenant may hold at once (jobs, pending trajectories, trainings, BC runs,
evaluations), checked the same way everywhere and answered with a 429 and ``Retry-After``.

``tenant_quota`` counts under the tenant's lock for that kind of resource (a Redis lock, renewed while held),
so two requests cannot both take the last place: the caller creates the resource inside the ``with`` block
(jobs, trainings, BC runs and evaluations all do). ``live_records`` counts the records of one kind that hold
a place: the same loop for trainings, BC runs and evaluations.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING

from redis import Redis
from redis.exceptions import LockError

from dexfactory.jobs.locks import renewed_lock
from dexfactory.jobs.redis_keys import tenant_lock_key

if TYPE_CHECKING:
    from dexfactory.jobs.queue import JobQueue
    from dexfactory.storage.base import ObjectStore

#: Seconds a tenant's quota lock lives without renewal, and how long a request waits for it.
QUOTA_LOCK_S = 30


class QuotaExceededError(RuntimeError):
    """The tenant holds as much as its quota allows: a 429, retry after ``retry_after_s``."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


@dataclass(frozen=True)
class Quota:
    """One limit: ``used()`` now, ``adding`` more from this request, at most ``limit`` (``setting`` names it)."""

    what: str  # "BC runs are queued or running": read as "3 of your BC runs are queued or running"
    setting: str
    limit: int
    used: Callable[[], int]
    adding: int = 1
    advice: str = "retry once one has ended, or cancel one"


def check_quotas(quotas: Sequence[Quota], retry_after_s: int) -> None:
    """Raise ``QuotaExceededError`` for the first quota this request would pass."""
    for quota in quotas:
        used = quota.used()
        if used + quota.adding > quota.limit:
            adds = f" and this request adds {quota.adding}" if quota.adding != 1 else ""
            raise QuotaExceededError(
                f"{used} of your {quota.what}{adds} (limit {quota.limit}, {quota.setting}): {quota.advice}",
                retry_after_s,
            )


@contextmanager
def tenant_quota(redis: Redis, kind: str, tenant: str, quotas: Sequence[Quota], retry_after_s: int) -> Iterator[None]:
    """Check ``quotas`` under the tenant's lock for ``kind``; the block (which creates the resource) runs
    while the lock is held."""
    with renewed_lock(redis, tenant_lock_key(kind, tenant), QUOTA_LOCK_S, wait_s=QUOTA_LOCK_S) as held:
        if not held:
            raise LockError(f"tenant {tenant}: another request creating {kind} held the lock for {QUOTA_LOCK_S} s")
        check_quotas(quotas, retry_after_s)
        yield


def live_records(store: ObjectStore, queue: JobQueue, prefix: str, active_task: Callable[[str], str | None]) -> int:
    """How many records under ``prefix`` hold a place: ``active_task(record_id)`` is the RQ task id of a
    record that says it is queued or running (None for any other); one whose task has ended, or is gone
    without ending the record (a lost worker), holds none, so it cannot hold a place forever."""
    tasks = [active_task(key.rsplit("/", 1)[-1]) for key in store.list(prefix)]
    return sum(queue.alive([t for t in tasks if t is not None]))
