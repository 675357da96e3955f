"""The job record: the durable truth about a generation job, ``jobs/<job_id>/job.json`` in the object store.

``dexfactory.jobs.lifecycle`` writes it for the services, ``dexfactory.jobs.embedded`` for a job run in one
process: when the job is created (``queued``) and when it ends (``succeeded``, ``failed`` or
``cancelled``, with a final progress snapshot). Everything in between (which
shards run, how many episodes were accepted) is live progress in Redis, so workers never race on the
record. ``running`` is therefore derived, never stored: a queued job whose shards have started.
"""

from __future__ import annotations

import logging
import secrets
import time
from datetime import UTC, datetime
from enum import StrEnum

from pydantic import BaseModel, ConfigDict, Field

from dexfactory.datasets import layout
from dexfactory.datasets.spec import GenerationSpec
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

log = logging.getLogger(__name__)


class JobState(StrEnum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


TERMINAL_STATES = frozenset({JobState.succeeded, JobState.failed, JobState.cancelled})


class JobProgress(BaseModel):
    """How far a job is: shards, rollouts and accepted episodes, and the rate they arrive at."""

    model_config = ConfigDict(frozen=True, populate_by_name=True, serialize_by_alias=True)

    shards_total: int = Field(ge=0)
    shards_done: int = Field(0, ge=0)
    shards_running: int = Field(0, ge=0)
    shards_failed: int = Field(0, ge=0, description="shards that failed on their last try")
    shard_tries: int = Field(0, ge=0, description="shard executions, retries included")
    target: int = Field(ge=0, description="accepted episodes the job asks for")
    attempted: int = Field(0, ge=0, description="rollouts so far, accepted or not")
    accepted: int = Field(0, ge=0, description="accepted episodes so far")
    yield_: float = Field(0.0, alias="yield", ge=0.0, le=1.0, description="accepted / attempted")
    rate_per_s: float | None = Field(None, ge=0.0, description="accepted episodes per second since the start")
    eta_s: float | None = Field(None, ge=0.0, description="seconds to the target at the current rate")
    started_at: datetime | None = None


class JobResult(BaseModel):
    """What a finished job left behind: the dataset (tenant-relative id) and its counts."""

    model_config = ConfigDict(frozen=True)

    dataset_id: str
    rejected_dataset_id: str | None = None
    dataset_episodes: int = Field(ge=0, description="episodes in the dataset after this job")
    accepted: int = Field(ge=0)
    attempted: int = Field(ge=0)


class JobRecord(BaseModel):
    model_config = ConfigDict(frozen=True)

    job_id: str
    tenant: str
    state: JobState = JobState.queued
    spec: GenerationSpec
    request_hash: str = Field(description="SHA-256 of the canonical spec: what Idempotency-Key replays compare")
    idempotency_key: str | None = None
    created_at: datetime
    updated_at: datetime
    result: JobResult | None = None
    progress: JobProgress | None = Field(None, description="final snapshot, written when the job ends")
    errors: list[str] = Field(default_factory=list)

    @property
    def store_dataset_id(self) -> str:
        """The dataset's id at store level: datasets/<tenant>/<dataset_id>/."""
        return layout.tenant_dataset_id(self.tenant, self.spec.target.id)

    def with_state(self, state: JobState, **changes: object) -> JobRecord:
        return self.model_copy(update={"state": state, "updated_at": now(), **changes})


class JobNotFoundError(LookupError):
    pass


def now() -> datetime:
    return datetime.now(UTC)


def new_resource_id(kind: str) -> str:
    """``<kind>-<ms since epoch, hex>-<random>``: unique, and sorting by id sorts by creation time."""
    return f"{kind}-{int(time.time() * 1000):012x}-{secrets.token_hex(4)}"


def resource_age_s(resource_id: str) -> float:
    """Seconds since a ``new_resource_id`` was made (from the time in it)."""
    return time.time() - int(resource_id.split("-")[1], 16) / 1000


def save_job(store: ObjectStore, record: JobRecord) -> None:
    store.put_json(layout.job_record_key(record.job_id), record.model_dump(mode="json", by_alias=True))


def load_job(store: ObjectStore, job_id: str) -> JobRecord:
    try:
        return JobRecord.model_validate(store.get_json(layout.job_record_key(job_id)))
    except ObjectNotFoundError:
        raise JobNotFoundError(f"no job {job_id!r}") from None
    except ValueError as exc:  # written by another code version: a 404 to clients, the details in the log
        log.error("job %s: unreadable record: %s", job_id, exc)
        raise JobNotFoundError(f"no job {job_id!r}") from None
