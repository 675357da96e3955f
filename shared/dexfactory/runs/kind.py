"""A kind of run and its typed record in the object store: ``<folder>/<run_id>/<file>``.

Every kind reads, writes and updates its record the same way. Reading refuses an id that cannot name a
record (a '/' in it, say) before it reaches the store: such an id is simply not found. The services' ids have
the run id format (``ids``); the local commands let a user name a run, so any one-segment id reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ConfigDict

from dexfactory.runs.ids import new_run_id, run_id_pattern
from dexfactory.runs.status import ACTIVE, RunStatus
from dexfactory.storage.base import ObjectStore
from dexfactory.storage.records import is_record_id, read_record, update_record

R = TypeVar("R", bound=BaseModel)


class RunTimes(BaseModel):
    """What every run's record says of where it stands, whatever its kind: its status, when it started,
    finished and was last written, and the error that ended it (each kind says when it was made)."""

    status: RunStatus
    started_at: datetime | None = None
    finished_at: datetime | None = None
    updated_at: datetime | None = None
    error: str | None = None


class RunState(RunTimes):
    """Any run's record read as ``RunTimes`` alone: enough to end a lost run's record without knowing its
    model (every other field is kept as stored)."""

    model_config = ConfigDict(extra="allow")


def fail_if_active(store: ObjectStore, key: str, error: str) -> bool:
    """End the record at ``key`` ``failed`` with ``error`` if it is still queued or running; whether it did."""
    current = read_record(store, key, RunState)
    if current is None or current.status not in ACTIVE:
        return False
    update_record(store, key, RunState, {"status": RunStatus.failed, "error": error, "finished_at": datetime.now(UTC)})
    return True


@dataclass(frozen=True)
class RunKind(Generic[R]):
    """:param prefix: the ids' prefix (``ids.JOB``, ``ids.POLICY``, …).
    :param folder: the store folder of its records ("jobs", "policies", "bc-runs", "evaluations").
    :param file: the record's file name in the run's folder.
    :param record: the record's pydantic model.
    :param id_field: the record's field that holds the id.
    :param noun: what one is called in messages ("BC run")."""

    prefix: str
    folder: str
    file: str
    record: type[R]
    id_field: str
    noun: str

    @property
    def id_pattern(self) -> str:
        return run_id_pattern(self.prefix)

    def new_id(self) -> str:
        return new_run_id(self.prefix)

    def prefix_key(self, run_id: str) -> str:
        """The run's folder in the store, ``<folder>/<run_id>/``: its record and whatever else it writes."""
        return f"{self.folder}/{run_id}/"

    def key(self, run_id: str) -> str:
        return self.prefix_key(run_id) + self.file

    def read(self, store: ObjectStore, run_id: str) -> R | None:
        """The run's record; None when there is none (an id no record can have included)."""
        return read_record(store, self.key(run_id), self.record) if is_record_id(run_id) else None

    def write(self, store: ObjectStore, record: R) -> None:
        store.put_json(self.key(getattr(record, self.id_field)), record.model_dump(mode="json", by_alias=True))

    def update(self, store: ObjectStore, run_id: str, /, **fields: Any) -> R:
        """Read-modify-write of the run's record, so fields another writer owns (the API's ``tenant``)
        survive."""
        return update_record(store, self.key(run_id), self.record, fields)

    def upsert(self, store: ObjectStore, run_id: str, /, **fields: Any) -> R:
        """``update``, or a new record of ``fields`` when there is none (the local commands' trainings)."""
        return update_record(store, self.key(run_id), self.record, fields, new={self.id_field: run_id})
