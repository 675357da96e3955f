"""Closed-loop evaluations: run a policy in simulation on listed objects, answered in the seed's Table form.

The API checks what only the server can (the policy exists, is the tenant's or the shipped default, and has
finished training; the cost, objects × trials, is within ``max_evaluation_trials``), writes the ``queued``
record (``EvaluationRecord``, with the tenant) and the tenant's marker, and enqueues the evaluation on ``bc``.
The bc worker (``services.bc_trainer.evaluation_task.run_evaluation``) updates the record as it runs.

A tenant has at most ``max_evaluations_per_tenant`` evaluations queued or running (429 with ``Retry-After``
past it; counted under a per-tenant Redis lock, so two POSTs cannot both take the last place). ``POST
/evaluations/{id}/cancel`` sets the cancel flag (``dexfactory.jobs.queue.evaluation_cancel_key``; a running
evaluation stops after its current trial and the worker writes ``cancelled``), takes a queued one off the
queue and writes it ``cancelled``; an ended one is a 409.
"""

from __future__ import annotations

import logging
from typing import Annotated

from dexfactory.bc.evaluation_record import (
    EVALUATION_ID,
    EVALUATIONS,
    EvaluationProgress,
    EvaluationRecord,
    EvaluationSpec,
    bc_mismatch,
    read_evaluation,
    update_evaluation,
    write_evaluation,
)
from dexfactory.bc.record import bc_run_evaluations_prefix, read_bc_run
from dexfactory.datasets import layout
from dexfactory.jobs.lifecycle import JobRejectedError
from dexfactory.jobs.queue import evaluation_task_id
from dexfactory.jobs.quota import Quota, live_records, tenant_quota
from dexfactory.jobs.record import now
from dexfactory.rl.policy_record import tenant_policy
from dexfactory.runs import ACTIVE
from dexfactory.skill.timing import SkillTiming
from dexfactory.storage.base import StorageError
from fastapi import HTTPException, Path, Query, Response, status
from pydantic import ValidationError

from services.api.api.deps import ContextDep, TenantDep
from services.api.api.json_body import api_router
from services.api.context import ServiceContext
from services.api.models import UNREADABLE_BODY, ErrorMessage, Evaluation, EvaluationList
from services.api.pagination import page

log = logging.getLogger(__name__)

router = api_router(prefix="/evaluations", tags=["evaluations"], responses={401: {"model": ErrorMessage}})

#: What the record of an evaluation that could not be queued says (its tenant reads it: no hosts, no exception).
NOT_QUEUED = "not queued: the queue or the object store was unavailable; submit it again"

EvaluationIdPath = Annotated[
    str, Path(pattern=EVALUATION_ID, description="an evaluation id, as POST /evaluations returned it")
]


def _owned(ctx: ServiceContext, tenant: str, evaluation_id: str) -> EvaluationRecord | None:
    """The tenant's evaluation; None when it does not exist, is unreadable, or is another tenant's."""
    try:
        record = read_evaluation(ctx.store, evaluation_id)
    except ValidationError:
        log.warning("evaluation %s: unreadable record", evaluation_id, exc_info=True)
        return None
    return record if record is not None and record.tenant == tenant else None


def _view(record: EvaluationRecord) -> Evaluation:
    return Evaluation.model_validate(record.model_dump(include=set(Evaluation.model_fields)))


def _policy_problem(ctx: ServiceContext, tenant: str, spec: EvaluationSpec) -> str | None:
    """Why the spec's policy cannot be evaluated for this tenant (None: it can)."""
    ref = spec.policy
    if ref.kind == "reference":
        return None
    if ref.kind == "bc":
        run = read_bc_run(ctx.store, ref.id or "")
        if run is None or run.tenant != tenant:
            return f"no BC run {ref.id!r}; give the id of one of your BC runs"
        if run.status != "succeeded" or run.checkpoint is None:
            return f"BC run {ref.id!r} is {run.status!r}, not a trained policy yet"
        problem = bc_mismatch(run.data_signature, spec.hand)
        return f"BC run {ref.id!r} cannot be evaluated here: {problem}" if problem else None
    record = tenant_policy(ctx.store, ref.id or "", tenant)  # the tenant's own, or the shipped default
    if record is None:
        return f"no policy {ref.id!r}; give 'default' or the id of one of your residual policies"
    problem = record.not_trained() or record.mismatch(spec.hand, SkillTiming())
    return f"policy {ref.id!r} cannot be evaluated here: {problem}" if problem else None


def _active_evaluations(ctx: ServiceContext, tenant: str) -> int:
    """The tenant's evaluations that hold a place (queued or running, their RQ job alive)."""

    def task(evaluation_id: str) -> str | None:
        record = _owned(ctx, tenant, evaluation_id)
        active = record is not None and record.status in ACTIVE
        return evaluation_task_id(evaluation_id) if active else None

    return live_records(ctx.store, ctx.queue, layout.tenant_prefix(tenant, "evaluations"), task)


def _make(ctx: ServiceContext, tenant: str, spec: EvaluationSpec) -> EvaluationRecord:
    """Count, write the record and the markers, enqueue: under the tenant's creation lock, so two POSTs
    cannot both take the last place."""
    s = ctx.settings
    quota = Quota(
        "evaluations are queued or running", "max_evaluations_per_tenant", s.max_evaluations_per_tenant,
        lambda: _active_evaluations(ctx, tenant),
    )  # fmt: skip
    with tenant_quota(ctx.redis, "evaluations", tenant, [quota], s.busy_retry_after_s):
        evaluation_id = EVALUATIONS.new_id()
        record = EvaluationRecord(
            evaluation_id=evaluation_id, tenant=tenant, spec=spec, status="queued", created_at=now(),
            progress=EvaluationProgress(trials_total=spec.total_trials),
        )  # fmt: skip
        write_evaluation(ctx.store, record)
        try:
            ctx.store.put_json(
                layout.tenant_marker_key(tenant, "evaluations", evaluation_id), {"evaluation_id": evaluation_id}
            )
            if spec.policy.kind == "bc":
                ctx.store.put_json(bc_run_evaluations_prefix(spec.policy.id or "") + evaluation_id, {})
            ctx.queue.submit_evaluation(evaluation_id)
        except BaseException:  # no evaluation without its marker and queue entry: end it, then answer 503
            log.error("evaluation %s: not queued", evaluation_id, exc_info=True)  # details: the log, not the record
            try:
                update_evaluation(ctx.store, evaluation_id, status="failed", finished_at=now(), error=NOT_QUEUED)
            except (StorageError, ValidationError):
                log.warning("evaluation %s: could not end the record of one never queued", evaluation_id, exc_info=True)
            raise
    return record


@router.post(
    "",
    operation_id="create_evaluation",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Evaluate a policy in closed loop",
    responses={
        **UNREADABLE_BODY,
        429: {"model": ErrorMessage, "description": "too many of your evaluations are queued or running"},
    },
)
def create_evaluation(spec: EvaluationSpec, tenant: TenantDep, ctx: ContextDep, response: Response) -> Evaluation:
    """Queue the evaluation; ``Location`` is its URL: poll it for progress and, once it has succeeded, the
    per-object and per-group (ID, OOD) successes."""
    limit = ctx.settings.max_evaluation_trials
    if spec.total_trials > limit:
        raise JobRejectedError(
            ("trials_per_object",),
            f"{len(spec.objects)} objects × {spec.trials_per_object} trials = {spec.total_trials} trials, more than "
            f"max_evaluation_trials ({limit}): ask for fewer objects or trials",
            spec.trials_per_object,
        )
    problem = _policy_problem(ctx, tenant, spec)
    if problem:
        raise JobRejectedError(("policy", "id"), problem, spec.policy.id)
    record = _make(ctx, tenant, spec)
    response.headers["Location"] = f"/evaluations/{record.evaluation_id}"
    return _view(record)


@router.get("", operation_id="list_evaluations", summary="List evaluations")
def list_evaluations(
    tenant: TenantDep,
    ctx: ContextDep,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    cursor: Annotated[str | None, Query(pattern=EVALUATION_ID, description="next_cursor of the previous page")] = None,
) -> EvaluationList:
    """The tenant's evaluations, newest first."""

    def load(evaluation_id: str) -> Evaluation | None:
        record = _owned(ctx, tenant, evaluation_id)
        return _view(record) if record is not None else None

    items, next_cursor = page(ctx.store, tenant, "evaluations", limit=limit, cursor=cursor, load=load)
    return EvaluationList(items=items, next_cursor=next_cursor)


@router.get(
    "/{evaluation_id}",
    operation_id="get_evaluation",
    summary="Get an evaluation, its progress and results",
    responses={404: {"model": ErrorMessage}},
)
def get_evaluation(evaluation_id: EvaluationIdPath, tenant: TenantDep, ctx: ContextDep) -> Evaluation:
    """Progress (trials done of all) and, once it has succeeded, ``results``: per object and per group."""
    record = _owned(ctx, tenant, evaluation_id)
    if record is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no evaluation {evaluation_id!r}")
    return _view(record)


@router.post(
    "/{evaluation_id}/cancel",
    operation_id="cancel_evaluation",
    summary="Cancel an evaluation",
    responses={
        404: {"model": ErrorMessage},
        409: {"model": ErrorMessage, "description": "the evaluation has already ended"},
    },
)
def cancel_evaluation(evaluation_id: EvaluationIdPath, tenant: TenantDep, ctx: ContextDep) -> Evaluation:
    """A queued evaluation is taken off the queue and ends ``cancelled`` at once; a running one stops after
    its current trial, when the worker writes ``cancelled`` with the trials done (one whose worker is gone
    ends ``cancelled`` at once too). An ended evaluation is a 409."""
    record = _owned(ctx, tenant, evaluation_id)
    if record is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no evaluation {evaluation_id!r}")
    if record.status not in ACTIVE:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            f"evaluation {evaluation_id} has already ended ({record.status}): nothing to cancel",
        )
    ctx.queue.cancel_evaluation(evaluation_id)  # the flag first: whatever the record says next, the worker stops
    latest = _owned(ctx, tenant, evaluation_id) or record
    (alive,) = ctx.queue.alive([evaluation_task_id(evaluation_id)])
    if latest.status == "queued" or (latest.status == "running" and not alive):
        latest = update_evaluation(ctx.store, evaluation_id, status="cancelled", finished_at=now())
    return _view(latest)
