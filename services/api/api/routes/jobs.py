"""Generation jobs: create (idempotent with ``Idempotency-Key``), inspect, list, cancel.

Each route calls ``dexfactory.jobs.lifecycle.Jobs``; its errors become HTTP answers in ``services.api.main``
(422 rejected, 409 conflict, 429 busy, 404 not found)."""

from __future__ import annotations

from typing import Annotated

from dexfactory.datasets.spec import GenerationSpec
from dexfactory.jobs.lifecycle import Jobs
from dexfactory.jobs.record import JOBS, JobNotFoundError, JobRecord
from dexfactory.runs import RunStatus
from fastapi import Path, Query, Response, status

from services.api.api.deps import ContextDep, IdempotencyKeyHeader, JobsDep, TenantDep
from services.api.api.json_body import api_router
from services.api.models import UNREADABLE_BODY, ErrorMessage, Job, JobList
from services.api.pagination import page

router = api_router(prefix="/jobs", tags=["jobs"], responses={401: {"model": ErrorMessage}})

JOB_ID = JOBS.id_pattern
JobIdPath = Annotated[str, Path(pattern=JOB_ID, description="a job id, as POST /jobs returned it")]


def job_view(jobs: Jobs, record: JobRecord, *, fresh: bool = False) -> Job:
    """The job as a client sees it: the durable record and its live progress (``fresh``: created just now)."""
    now = jobs.view(record, fresh=fresh)
    return Job(
        job_id=record.job_id,
        state=now.state,
        dataset_id=record.spec.target.id,
        spec=record.spec,
        progress=now.progress,
        result=record.result,
        errors=now.errors,
        idempotency_key=record.idempotency_key,
        created_at=record.created_at,
        updated_at=record.updated_at,
    )


@router.post(
    "",
    operation_id="create_job",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Create a generation job",
    responses={
        **UNREADABLE_BODY,
        409: {
            "model": ErrorMessage,
            "description": "the dataset exists (and append is false), or another of your jobs, queued or running, "
            "writes it and one of the two makes it new",
        },
        429: {
            "model": ErrorMessage,
            "description": "too many of your jobs, trajectories or shards pending; retry after Retry-After seconds",
        },
    },
)
def create_job(
    spec: GenerationSpec,
    tenant: TenantDep,
    jobs: JobsDep,
    ctx: ContextDep,
    response: Response,
    idempotency_key: IdempotencyKeyHeader = None,
) -> Job:
    """Queue ``num_trajectories`` accepted grasp demonstrations from p(z) and p(φ) into a dataset.

    When this answers 202 the job is durable: its record is in the object store and its shards and finalize
    step are queued on ``sim`` (by the workers' recovery sweep, should Redis fail just then). ``Location`` is
    the job's URL; poll it for progress."""
    record, replayed = jobs.create(tenant, spec, idempotency_key)
    response.headers["Location"] = f"/jobs/{record.job_id}"
    if replayed:
        response.headers["Idempotent-Replayed"] = "true"
    else:
        ctx.metrics.jobs_created.inc()
    return job_view(jobs, record, fresh=not replayed)


@router.get("", operation_id="list_jobs", summary="List jobs")
def list_jobs(
    tenant: TenantDep,
    jobs: JobsDep,
    state: Annotated[RunStatus | None, Query(description="only jobs in this state")] = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    cursor: Annotated[str | None, Query(pattern=JOB_ID, description="next_cursor of the previous page")] = None,
) -> JobList:
    """The tenant's jobs, newest first."""

    def load(job_id: str) -> Job | None:
        try:
            view = job_view(jobs, jobs.get(tenant, job_id))
        except JobNotFoundError:  # its POST died before writing the record
            return None
        return view if state is None or view.state == state else None

    items, next_cursor = page(jobs.store, tenant, "jobs", limit=limit, cursor=cursor, load=load)
    return JobList(items=items, next_cursor=next_cursor)


@router.get(
    "/{job_id}",
    operation_id="get_job",
    summary="Get a job and its progress",
    responses={404: {"model": ErrorMessage}},
)
def get_job(job_id: JobIdPath, tenant: TenantDep, jobs: JobsDep) -> Job:
    return job_view(jobs, jobs.get(tenant, job_id))


@router.post(
    "/{job_id}/cancel",
    operation_id="cancel_job",
    summary="Cancel a job",
    responses={
        404: {"model": ErrorMessage},
        409: {"model": ErrorMessage, "description": "the job has already ended, or is being finalized"},
    },
)
def cancel_job(job_id: JobIdPath, tenant: TenantDep, jobs: JobsDep, ctx: ContextDep) -> Job:
    """Remove the job's pending shards; running shards stop after their current rollout. Finished shards
    stay in the store, but no dataset is written. Once the finalize step has started writing the dataset the
    job can no longer be cancelled (409): it ends on its own."""
    cancelled = jobs.cancel(tenant, job_id)
    ctx.metrics.jobs_cancelled.inc()
    return job_view(jobs, cancelled)
