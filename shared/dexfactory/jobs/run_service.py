"""One service for the runs a single worker task carries out — residual trainings, BC runs, evaluations:
create one (under the tenant's quota, with Idempotency-Key replays; the record, the tenant's marker and the
queue entry all or nothing), find the tenant's own, count the active ones, cancel one.

A kind of run is a ``RunType``: its record (``RunKind``), its queue task and the words its messages use.
Generation jobs, whose many shards need more, have ``dexfactory.jobs.lifecycle.Jobs``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ValidationError
from redis import Redis

from dexfactory.datasets import layout
from dexfactory.jobs.idempotency import IdempotencyKeys
from dexfactory.jobs.queue import JobQueue
from dexfactory.jobs.quota import Quota, live_records, tenant_quota
from dexfactory.runs import ACTIVE, RunKind, RunStatus
from dexfactory.settings import Settings
from dexfactory.storage.base import ObjectStore, StorageError

log = logging.getLogger(__name__)

R = TypeVar("R", bound=BaseModel)

#: What the record of a run that could not be queued says (its tenant reads it: no hosts, no exception text).
NOT_QUEUED = "not queued: the queue or the object store was unavailable; submit it again"


class RunNotFoundError(LookupError):
    """No such run of the tenant's (missing, unreadable or another tenant's alike): a 404."""


class RunEndedError(RuntimeError):
    """The run has ended: nothing to cancel (a 409)."""


@dataclass(frozen=True)
class RunType(Generic[R]):
    """:param kind: the run's record in the store.
    :param noun: what it is called in messages ("BC run").
    :param task_id: its RQ task's id.
    :param submit: put it on its queue (``JobQueue.submit_bc`` …), by id.
    :param quota: what the tenant's limit counts ("BC runs are queued or running") and the setting it is.
    :param cancel: set its cancel flag and take it off the queue if it has not started (None: no cancel)."""

    kind: RunKind[R]
    noun: str
    task_id: Callable[[str], str]
    submit: Callable[[JobQueue, str], None]
    quota: tuple[str, str]
    cancel: Callable[[JobQueue, str], bool] | None = None

    @property
    def markers(self) -> str:
        """The kind's folder of tenant markers (``layout.tenant_prefix``)."""
        return self.kind.folder


class RunService(Generic[R]):
    """The runs of one ``RunType`` in one factory (its store, Redis, queues and settings)."""

    def __init__(self, run_type: RunType[R], store: ObjectStore, redis: Redis, queue: JobQueue, settings: Settings):
        self.type, self.store, self.redis, self.queue, self.settings = run_type, store, redis, queue, settings

    def owned(self, tenant: str, run_id: str) -> R | None:
        """The tenant's run; None when it does not exist, is unreadable, or is another tenant's (one damaged
        record must not break the tenant's listing, its quota count or its other runs)."""
        try:
            record = self.type.kind.read(self.store, run_id)
        except ValidationError:  # a record no model reads: as good as missing to a client
            log.warning("%s %s: unreadable record", self.type.noun, run_id, exc_info=True)
            return None
        return record if record is not None and getattr(record, "tenant", None) == tenant else None

    def get(self, tenant: str, run_id: str) -> R:
        record = self.owned(tenant, run_id)
        if record is None:
            raise RunNotFoundError(f"no {self.type.noun} {run_id!r}")
        return record

    def active(self, tenant: str) -> int:
        """The tenant's runs that hold a place (queued or running, their RQ job alive)."""

        def task(run_id: str) -> str | None:
            record = self.owned(tenant, run_id)
            return self.type.task_id(run_id) if record is not None and _status(record) in ACTIVE else None

        return live_records(self.store, self.queue, layout.tenant_prefix(tenant, self.type.markers), task)

    def create(
        self,
        tenant: str,
        new_record: Callable[[str], R],
        *,
        idempotency_key: str | None = None,
        request_hash: str | None = None,
        also_write: Callable[[str], None] | None = None,
    ) -> tuple[R, bool]:
        """The new run (``new_record(run_id)``, written ``queued``), or the one an earlier request with the same
        Idempotency-Key and ``request_hash`` made (then True). ``also_write(run_id)``: what else must exist
        before it is queued (a marker elsewhere)."""
        if idempotency_key is None:
            return self._make(tenant, self.type.kind.new_id(), new_record, also_write), False
        assert request_hash is not None, "an Idempotency-Key compares request hashes"
        keys = IdempotencyKeys(self.redis, self.type.kind.prefix, self.settings.idempotency_ttl_s)
        return keys.create(
            tenant, idempotency_key, request_hash,
            make=lambda run_id: self._make(tenant, run_id, new_record, also_write),
            find=lambda run_id: self.owned(tenant, run_id),
        )  # fmt: skip

    def _make(
        self, tenant: str, run_id: str, new_record: Callable[[str], R], also_write: Callable[[str], None] | None
    ) -> R:
        """Count, write the record and the marker, enqueue: under the tenant's creation lock, so two requests
        cannot both take the last place. A run that could not be queued is ended ``failed`` before the error
        propagates (a 503): no record waits for a queue entry that never comes."""
        what, setting = self.type.quota
        quota = Quota(what, setting, int(getattr(self.settings, setting)), lambda: self.active(tenant))
        with tenant_quota(self.redis, self.type.markers, tenant, [quota], self.settings.busy_retry_after_s):
            record = new_record(run_id)
            self.type.kind.write(self.store, record)
            try:
                marker = layout.tenant_marker_key(tenant, self.type.markers, run_id)
                self.store.put_json(marker, {self.type.kind.id_field: run_id})
                if also_write is not None:
                    also_write(run_id)
                self.type.submit(self.queue, run_id)
            except BaseException:
                log.error("%s %s: not queued", self.type.noun, run_id, exc_info=True)  # details: the log only
                try:
                    self.type.kind.update(
                        self.store, run_id, status=RunStatus.failed, finished_at=_now(), error=NOT_QUEUED
                    )
                except (StorageError, ValidationError):
                    log.warning("%s %s: could not end the record of a run never queued", self.type.noun, run_id)
                raise
        return record

    def cancel(self, tenant: str, run_id: str) -> R:
        """A queued run is taken off the queue and ends ``cancelled`` at once; a running one stops at its
        worker's next look at the cancel flag, which then writes ``cancelled`` (one whose worker is gone ends
        ``cancelled`` at once too). An ended run raises ``RunEndedError``."""
        assert self.type.cancel is not None, f"a {self.type.noun} cannot be cancelled"
        record = self.get(tenant, run_id)
        if _status(record) not in ACTIVE:
            raise RunEndedError(f"{self.type.noun} {run_id} has already ended ({_status(record)}): nothing to cancel")
        self.type.cancel(self.queue, run_id)  # the flag first: whatever the record says next, the worker stops
        latest = self.owned(tenant, run_id) or record
        (alive,) = self.queue.alive([self.type.task_id(run_id)])
        if _status(latest) == RunStatus.queued or (_status(latest) == RunStatus.running and not alive):
            latest = self.type.kind.update(self.store, run_id, status=RunStatus.cancelled, finished_at=_now())
        return latest


def _status(record: Any) -> RunStatus:
    return RunStatus(record.status)


def _now() -> datetime:
    return datetime.now(UTC)
