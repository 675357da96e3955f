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

from typing import Annotated

from dexfactory.bc.evaluation_record import (
    EVALUATION_ID,
    EVALUATIONS,
    EvaluationProgress,
    EvaluationRecord,
    EvaluationSpec,
    bc_mismatch,
)
from dexfactory.bc.record import bc_run_evaluations_prefix, read_bc_run
from dexfactory.jobs.lifecycle import JobRejectedError
from dexfactory.jobs.queue import evaluation_task_id
from dexfactory.jobs.record import now
from dexfactory.jobs.run_service import RunType
from dexfactory.objects.library import ObjectRefError, resolve_ref
from dexfactory.rl.policy_record import tenant_policy
from dexfactory.skill.timing import SkillTiming
from fastapi import Path, Query, Response, status

from services.api.api.deps import ContextDep, TenantDep
from services.api.api.json_body import api_router
from services.api.context import ServiceContext
from services.api.models import UNREADABLE_BODY, ErrorMessage, Evaluation, EvaluationList
from services.api.pagination import page

router = api_router(prefix="/evaluations", tags=["evaluations"], responses={401: {"model": ErrorMessage}})

EVALUATION = RunType(
    kind=EVALUATIONS,
    noun="evaluation",
    task_id=evaluation_task_id,
    submit=lambda queue, evaluation_id: queue.submit_evaluation(evaluation_id),
    cancel=lambda queue, evaluation_id: queue.cancel_evaluation(evaluation_id),
    quota=("evaluations are queued or running", "max_evaluations_per_tenant"),
)

EvaluationIdPath = Annotated[
    str, Path(pattern=EVALUATION_ID, description="an evaluation id, as POST /evaluations returned it")
]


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


def _with_library_objects(ctx: ServiceContext, tenant: str, spec: EvaluationSpec) -> EvaluationSpec:
    """The spec with its library objects resolved to their content (what the trials grasp, even if an object
    is deleted meanwhile)."""
    objects = []
    for i, obj in enumerate(spec.objects):
        if obj.library_object is not None:
            try:
                ref = resolve_ref(ctx.store, tenant, obj.library_object, i)
            except ObjectRefError as error:
                raise JobRejectedError(("objects", i, "library_object", "id"), str(error), error.object_id) from error
            obj = obj.model_copy(update={"library_object": ref})
        objects.append(obj)
    return spec.model_copy(update={"objects": objects})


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
    spec = _with_library_objects(ctx, tenant, spec)

    def new_record(evaluation_id: str) -> EvaluationRecord:
        return EvaluationRecord(
            evaluation_id=evaluation_id, tenant=tenant, spec=spec, status="queued", created_at=now(),
            progress=EvaluationProgress(trials_total=spec.total_trials),
        )  # fmt: skip

    def listed_under_its_bc_run(evaluation_id: str) -> None:
        if spec.policy.kind == "bc":
            ctx.store.put_json(bc_run_evaluations_prefix(spec.policy.id or "") + evaluation_id, {})

    record, _ = ctx.runs(EVALUATION).create(tenant, new_record, also_write=listed_under_its_bc_run)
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
        record = ctx.runs(EVALUATION).owned(tenant, evaluation_id)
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
    return _view(ctx.runs(EVALUATION).get(tenant, evaluation_id))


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
    return _view(ctx.runs(EVALUATION).cancel(tenant, evaluation_id))
