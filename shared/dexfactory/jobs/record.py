"""The job record: the durable truth about a generation job, ``jobs/<job_id>/job.json`` in the object store.

``dexfactory.jobs.lifecycle`` writes it for the services, ``dexfactory.generation.embedded`` for a job run in one
process: when the job is created (``queued``) and when it ends (``succeeded``, ``failed`` or
``cancelled``, with a final progress snapshot). Everything in between (which
shards run, how many episodes were accepted) is live progress in Redis, so workers never race on the
record. ``running`` is therefore derived, never stored: a queued job whose shards have started.
"""

from __future__ import annotations

import logging
from datetime import UTC, datetime

from pydantic import BaseModel, ConfigDict, Field

from dexfactory.datasets import layout
from dexfactory.datasets.spec import GenerationSpec
from dexfactory.runs import RunKind, RunStatus, ids
from dexfactory.storage.base import ObjectStore

log = logging.getLogger(__name__)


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
    state: RunStatus = RunStatus.queued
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

    def with_state(self, state: RunStatus, **changes: object) -> JobRecord:
        return self.model_copy(update={"state": state, "updated_at": now(), **changes})


class JobNotFoundError(LookupError):
    pass


def now() -> datetime:
    return datetime.now(UTC)


JOBS = RunKind(
    prefix=ids.JOB,
    folder=layout.JOBS.rstrip("/"),
    file=layout.JOB_RECORD,
    record=JobRecord,
    id_field="job_id",
    noun="job",
)
save_job = JOBS.write


def load_job(store: ObjectStore, job_id: str) -> JobRecord:
    try:
        record = JOBS.read(store, job_id)
    except ValueError as exc:  # written by another code version: a 404 to clients, the details in the log
        log.error("job %s: unreadable record: %s", job_id, exc)
        record = None
    if record is None:
        raise JobNotFoundError(f"no job {job_id!r}")
    return record
