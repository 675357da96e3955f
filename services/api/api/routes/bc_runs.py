"""Behaviour-cloning runs: queue a vision BC run on ``bc``, follow it, list the tenant's runs, cancel one.

The API checks what only the server can (the datasets exist for this tenant, ``init_from`` names a finished
run of the tenant's that fits, the tenant's limit of concurrent runs), writes the ``queued`` record
(``BCRunRecord``, with the tenant) and the tenant's marker, and enqueues the run. The bc trainer
(``services.bc_trainer.worker.train_bc_run``) updates the record read-modify-write and keeps ``tenant``; it
stops a run whose cancel flag (``dexfactory.jobs.queue.bc_cancel_key``) is set or whose record says
``cancelled``.
"""

from __future__ import annotations

from typing import Annotated

from dexfactory.bc.record import (
    BC_RUNS,
    BCRunRecord,
    bc_run_evaluations_prefix,
    init_from_problem,
)
from dexfactory.bc.spec import BC_RUN_ID, BCRunSpec, decoded_bytes
from dexfactory.datasets import layout
from dexfactory.datasets.manifest import load_manifest
from dexfactory.datasets.spec import spec_json_digest
from dexfactory.jobs.queue import bc_task_id
from dexfactory.jobs.record import now
from dexfactory.jobs.run_service import RunType
from dexfactory.runs import RunStatus
from fastapi import Path, Query, Response, status

from services.api.api.deps import ContextDep, IdempotencyKeyHeader, TenantDep
from services.api.api.json_body import api_router
from services.api.api.rejection import rejected
from services.api.context import ServiceContext
from services.api.models import UNREADABLE_BODY, BCRun, BCRunList, ErrorMessage
from services.api.pagination import page

router = api_router(prefix="/bc-runs", tags=["bc-runs"], responses={401: {"model": ErrorMessage}})

BCRunIdPath = Annotated[str, Path(pattern=BC_RUN_ID, description="a BC run id, as POST /bc-runs returned it")]

BC_RUN = RunType(
    kind=BC_RUNS,
    noun="BC run",
    task_id=bc_task_id,
    submit=lambda queue, run_id: queue.submit_bc(run_id),
    cancel=lambda queue, run_id: queue.cancel_bc(run_id),
    quota=("BC runs are queued or running", "max_bc_runs_per_tenant"),
)


def _view(record: BCRunRecord) -> BCRun:
    """The run as its tenant sees it: the record less the tenant, dataset ids relative to the tenant."""
    data = record.model_dump(include=set(BCRun.model_fields))
    prefix = layout.tenant_dataset_id(record.tenant, "")
    for ref in data["manifests"]:
        ref["dataset_id"] = ref["dataset_id"].removeprefix(prefix)
    return BCRun.model_validate(data)


def _check(ctx: ServiceContext, tenant: str, spec: BCRunSpec) -> None:
    """What only the server can check: every dataset is the tenant's, the decoded mix fits the worker's
    memory bound, and ``init_from`` can be continued."""
    frames = 0
    for i, mix in enumerate(spec.datasets):
        manifest = load_manifest(ctx.store, layout.tenant_dataset_id(tenant, mix.id))
        if manifest is None:
            raise rejected(("body", "datasets", i, "id"), f"no dataset {mix.id!r}: name one of GET /datasets", mix.id)
        frames += int(manifest.get("info", {}).get("total_frames", 0))
    need_gb, limit_gb = decoded_bytes(frames, spec.inputs) / 1e9, ctx.settings.bc_max_decoded_gb
    if need_gb > limit_gb:
        raise rejected(
            ("body", "datasets"),
            f"the mix's {frames:,} frames decoded at {spec.inputs.image_size} px take {need_gb:.1f} GB, more than "
            f"the server's bc_max_decoded_gb ({limit_gb:g}): lower inputs.image_size or train on fewer datasets",
            [m.id for m in spec.datasets],
        )
    earlier = ctx.runs(BC_RUN).owned(tenant, spec.init_from) if spec.init_from else None
    problem = init_from_problem(earlier, spec, tenant)
    if problem:
        raise rejected(("body", "init_from"), problem, spec.init_from)


@router.post(
    "",
    operation_id="create_bc_run",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Train a vision BC policy",
    responses={
        **UNREADABLE_BODY,
        409: {"model": ErrorMessage, "description": "a request with the same Idempotency-Key is still running"},
        429: {"model": ErrorMessage, "description": "too many of your BC runs are queued or running"},
    },
)
def create_bc_run(
    spec: BCRunSpec,
    tenant: TenantDep,
    ctx: ContextDep,
    response: Response,
    idempotency_key: IdempotencyKeyHeader = None,
) -> BCRun:
    """Queue behaviour cloning on a weighted mix of the tenant's datasets (optionally continuing an earlier
    run). When this answers 202 the run's record is in the object store and it is queued on ``bc``;
    ``Location`` is its URL: poll it for progress, curves and, once it has succeeded, the checkpoint."""

    def new_record(run_id: str) -> BCRunRecord:  # checked as it is made: a replay answers what it answered
        _check(ctx, tenant, spec)
        return BCRunRecord(run_id=run_id, tenant=tenant, status="queued", spec=spec, created_at=now())

    record, replayed = ctx.runs(BC_RUN).create(
        tenant, new_record, idempotency_key=idempotency_key, request_hash=spec_json_digest(spec.model_dump_json())
    )
    response.headers["Location"] = f"/bc-runs/{record.run_id}"
    if replayed:
        response.headers["Idempotent-Replayed"] = "true"
    return _view(record)


@router.get("", operation_id="list_bc_runs", summary="List BC runs")
def list_bc_runs(
    tenant: TenantDep,
    ctx: ContextDep,
    status_: Annotated[RunStatus | None, Query(alias="status", description="only runs in this state")] = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    cursor: Annotated[str | None, Query(pattern=BC_RUN_ID, description="next_cursor of the previous page")] = None,
) -> BCRunList:
    """The tenant's BC runs, newest first."""

    def load(run_id: str) -> BCRun | None:
        record = ctx.runs(BC_RUN).owned(tenant, run_id)
        return _view(record) if record is not None and status_ in (None, record.status) else None

    items, next_cursor = page(ctx.store, tenant, "bc-runs", limit=limit, cursor=cursor, load=load)
    return BCRunList(items=items, next_cursor=next_cursor)


@router.get(
    "/{run_id}",
    operation_id="get_bc_run",
    summary="Get a BC run and its training progress",
    responses={404: {"model": ErrorMessage}},
)
def get_bc_run(run_id: BCRunIdPath, tenant: TenantDep, ctx: ContextDep) -> BCRun:
    """State, progress, loss curves, the manifests it trained on, the checkpoint and its evaluations."""
    record = ctx.runs(BC_RUN).get(tenant, run_id)
    prefix = bc_run_evaluations_prefix(run_id)
    evaluations = sorted(key.removeprefix(prefix) for key in ctx.store.list(prefix))
    return _view(record).model_copy(update={"evaluations": evaluations})


@router.post(
    "/{run_id}/cancel",
    operation_id="cancel_bc_run",
    summary="Cancel a BC run",
    responses={
        404: {"model": ErrorMessage},
        409: {"model": ErrorMessage, "description": "the run has already ended"},
    },
)
def cancel_bc_run(run_id: BCRunIdPath, tenant: TenantDep, ctx: ContextDep) -> BCRun:
    """A queued run is taken off the queue and ends ``cancelled`` at once; a running one stops at the
    trainer's next look at its cancel flag, which then writes ``cancelled`` (a run whose trainer is gone ends
    ``cancelled`` at once too). An ended run is a 409."""
    return _view(ctx.runs(BC_RUN).cancel(tenant, run_id))
