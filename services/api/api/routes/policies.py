"""Residual policies: queue a PPO training job on ``rl``, follow it, list the tenant's policies.

The API writes the initial ``queued`` record (``PolicyRecord``, with the tenant); the rl worker
(``services.rl_trainer.worker.train_policy``) updates it read-modify-write and keeps the fields it does not
own, such as ``tenant``.
"""

from __future__ import annotations

from typing import Annotated

from dexfactory.datasets import layout
from dexfactory.jobs.record import new_resource_id, now
from dexfactory.rl.policy_record import PolicyRecord, policy_record_key
from dexfactory.rl.spec import TrainingSpec
from dexfactory.storage.base import ObjectNotFoundError
from fastapi import APIRouter, HTTPException, Path, Query, status

from services.api.api.deps import ContextDep, TenantDep
from services.api.context import ServiceContext
from services.api.models import UNREADABLE_BODY, ErrorMessage, Policy, PolicyList
from services.api.pagination import page

router = APIRouter(prefix="/policies", tags=["policies"], responses={401: {"model": ErrorMessage}})

POLICY_ID = r"^pol-[0-9a-f]{12}-[0-9a-f]{8}$"
PolicyIdPath = Annotated[str, Path(pattern=POLICY_ID, description="a policy id, as POST /policies returned it")]


def _owned_record(ctx: ServiceContext, tenant: str, policy_id: str) -> PolicyRecord | None:
    try:
        record = PolicyRecord.model_validate(ctx.store.get_json(policy_record_key(policy_id)))
    except ObjectNotFoundError:
        return None
    return record if record.tenant == tenant else None


def _view(record: PolicyRecord) -> Policy:
    return Policy.model_validate(record.model_dump(include=set(Policy.model_fields)))


@router.post(
    "",
    operation_id="create_policy",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Train a policy",
    responses=UNREADABLE_BODY,
)
def create_policy(spec: TrainingSpec, tenant: TenantDep, ctx: ContextDep) -> Policy:
    """Queue residual PPO training; generate with the policy (a job's ``policy``) once it has succeeded."""
    policy_id = new_resource_id("pol")
    record = PolicyRecord(policy_id=policy_id, tenant=tenant, status="queued", spec=spec, created_at=now())
    ctx.store.put_json(policy_record_key(policy_id), record.model_dump(mode="json"))
    ctx.store.put_json(layout.tenant_marker_key(tenant, "policies", policy_id), {"policy_id": policy_id})
    ctx.queue.submit_training(policy_id, spec.model_dump(mode="json"))
    ctx.metrics.policies_created.inc()
    return _view(record)


@router.get("", operation_id="list_policies", summary="List policies")
def list_policies(
    tenant: TenantDep,
    ctx: ContextDep,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    cursor: Annotated[str | None, Query(pattern=POLICY_ID, description="next_cursor of the previous page")] = None,
) -> PolicyList:
    """The tenant's policies, newest first."""

    def load(policy_id: str) -> Policy | None:
        record = _owned_record(ctx, tenant, policy_id)
        return _view(record) if record is not None else None

    items, next_cursor = page(ctx.store, tenant, "policies", limit=limit, cursor=cursor, load=load)
    return PolicyList(items=items, next_cursor=next_cursor)


@router.get(
    "/{policy_id}",
    operation_id="get_policy",
    summary="Get a policy and its training progress",
    responses={404: {"model": ErrorMessage}},
)
def get_policy(policy_id: PolicyIdPath, tenant: TenantDep, ctx: ContextDep) -> Policy:
    record = _owned_record(ctx, tenant, policy_id)
    if record is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no policy {policy_id!r}")
    return _view(record)
