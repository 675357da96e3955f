"""Residual policies: queue a PPO training job on ``rl``, follow it, list the tenant's policies.

The API writes the initial ``queued`` record (``PolicyRecord``, with the tenant); the rl worker
(``services.rl_trainer.worker.train_policy``, by its id) updates it read-modify-write and keeps the fields it does not
own, such as ``tenant``.
"""

from __future__ import annotations

import logging
from typing import Annotated

from dexfactory.datasets import layout
from dexfactory.jobs.queue import train_task_id
from dexfactory.jobs.quota import Quota, live_records, tenant_quota
from dexfactory.jobs.record import now
from dexfactory.rl.policy_record import POLICIES, PolicyRecord, policy_record_key, write_policy_record
from dexfactory.rl.spec import TrainingSpec
from dexfactory.runs import ACTIVE
from dexfactory.storage.base import ObjectNotFoundError
from fastapi import HTTPException, Path, Query, status
from pydantic import ValidationError

from services.api.api.deps import ContextDep, TenantDep
from services.api.api.json_body import api_router
from services.api.api.rejection import rejected
from services.api.context import ServiceContext
from services.api.models import UNREADABLE_BODY, ErrorMessage, Policy, PolicyList
from services.api.pagination import page

log = logging.getLogger(__name__)
router = api_router(prefix="/policies", tags=["policies"], responses={401: {"model": ErrorMessage}})

POLICY_ID = POLICIES.id_pattern
PolicyIdPath = Annotated[str, Path(pattern=POLICY_ID, description="a policy id, as POST /policies returned it")]


def _owned_record(ctx: ServiceContext, tenant: str, policy_id: str) -> PolicyRecord | None:
    """The tenant's policy; None when it does not exist, is unreadable, or is another tenant's (one damaged
    record must not break the tenant's listing, its quota count or its other policies)."""
    try:
        record = PolicyRecord.model_validate(ctx.store.get_json(policy_record_key(policy_id)))
    except ObjectNotFoundError:
        return None
    except ValidationError:
        log.warning("policy %s: unreadable record", policy_id, exc_info=True)
        return None
    return record if record.tenant == tenant else None


#: A training in one of these states counts against the tenant's limit.


def _check_cost(ctx: ServiceContext, spec: TrainingSpec) -> None:
    """What one training may cost on this server: its steps, its parallel environments, its evaluations."""
    s = ctx.settings
    if spec.total_timesteps > s.max_training_timesteps:
        raise rejected(
            ("body", "total_timesteps"),
            f"total_timesteps must be at most {s.max_training_timesteps} on this server (max_training_timesteps), "
            f"got {spec.total_timesteps}",
            spec.total_timesteps,
        )
    if spec.n_envs > s.max_training_envs:
        raise rejected(
            ("body", "n_envs"),
            f"n_envs must be at most {s.max_training_envs} on this server (max_training_envs)",
            spec.n_envs,
        )
    evaluations = spec.total_timesteps // spec.eval_every_timesteps + 1
    # The validation runs the chosen checkpoint and the reference skill on each of its shapes.
    episodes = evaluations * spec.eval_shapes + 2 * spec.validation_shapes
    if episodes > s.max_training_eval_episodes:
        raise rejected(
            ("body", "eval_shapes"),
            f"{evaluations} evaluations (one every {spec.eval_every_timesteps} of {spec.total_timesteps} "
            f"timesteps, and a last one) × {spec.eval_shapes} shapes, and the validation's 2 × "
            f"{spec.validation_shapes}, make {episodes} evaluation episodes; this server allows at most "
            f"{s.max_training_eval_episodes} (max_training_eval_episodes): evaluate less often or on fewer shapes",
            spec.eval_shapes,
        )


def _active_trainings(ctx: ServiceContext, tenant: str) -> int:
    """The tenant's trainings that hold a place (queued or running, their RQ job alive)."""

    def task(policy_id: str) -> str | None:
        record = _owned_record(ctx, tenant, policy_id)
        return train_task_id(policy_id) if record is not None and record.status in ACTIVE else None

    return live_records(ctx.store, ctx.queue, layout.tenant_prefix(tenant, "policies"), task)


def _view(record: PolicyRecord) -> Policy:
    return Policy.model_validate(record.model_dump(include=set(Policy.model_fields)))


@router.post(
    "",
    operation_id="create_policy",
    status_code=status.HTTP_202_ACCEPTED,
    summary="Train a policy",
    responses={
        **UNREADABLE_BODY,
        429: {"model": ErrorMessage, "description": "too many of your trainings are queued or running"},
    },
)
def create_policy(spec: TrainingSpec, tenant: TenantDep, ctx: ContextDep) -> Policy:
    """Queue residual PPO training; generate with the policy (a job's ``policy``) once it has succeeded.

    A training costs at most ``max_training_timesteps`` steps, ``max_training_envs`` environments and
    ``max_training_eval_episodes`` evaluation episodes (a 422 names the limit); a tenant has at most
    ``max_trainings_per_tenant`` trainings queued or running (429 with ``Retry-After``)."""
    _check_cost(ctx, spec)
    s = ctx.settings
    quota = Quota(
        "trainings are queued or running", "max_trainings_per_tenant", s.max_trainings_per_tenant,
        lambda: _active_trainings(ctx, tenant),
    )  # fmt: skip
    with tenant_quota(ctx.redis, "policies", tenant, [quota], s.busy_retry_after_s):
        policy_id = POLICIES.new_id()
        record = PolicyRecord(policy_id=policy_id, tenant=tenant, status="queued", spec=spec, created_at=now())
        write_policy_record(ctx.store, record)
        ctx.store.put_json(layout.tenant_marker_key(tenant, "policies", policy_id), {"policy_id": policy_id})
        ctx.queue.submit_training(policy_id)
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
