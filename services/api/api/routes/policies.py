"""Residual policies: queue a PPO training job on ``rl``, follow it, list the tenant's policies.

The API writes the initial ``queued`` record (``PolicyRecord``, with the tenant); the rl worker
(``services.rl_trainer.worker.train_policy``, by its id) updates it read-modify-write and keeps the fields it does not
own, such as ``tenant``.
"""

from __future__ import annotations

from typing import Annotated

from dexfactory.distributions import LibraryObjects
from dexfactory.jobs.queue import train_task_id
from dexfactory.jobs.record import now
from dexfactory.jobs.run_service import RunType
from dexfactory.objects.library import ObjectRefError, resolve_objects
from dexfactory.rl.policy_record import POLICIES, PolicyRecord
from dexfactory.rl.spec import TrainingSpec
from fastapi import Path, Query, status

from services.api.api.deps import ContextDep, TenantDep
from services.api.api.json_body import api_router
from services.api.api.rejection import rejected
from services.api.context import ServiceContext
from services.api.models import UNREADABLE_BODY, ErrorMessage, Policy, PolicyList
from services.api.pagination import page

router = api_router(prefix="/policies", tags=["policies"], responses={401: {"model": ErrorMessage}})

POLICY_ID = POLICIES.id_pattern
PolicyIdPath = Annotated[str, Path(pattern=POLICY_ID, description="a policy id, as POST /policies returned it")]


POLICY = RunType(
    kind=POLICIES,
    noun="policy",
    task_id=train_task_id,
    submit=lambda queue, policy_id: queue.submit_training(policy_id),
    quota=("trainings are queued or running", "max_trainings_per_tenant"),
)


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
    if isinstance(spec.object_distribution, LibraryObjects):  # trains on what the tenant imported, by content
        try:
            spec = spec.model_copy(
                update={"object_distribution": resolve_objects(ctx.store, tenant, spec.object_distribution)}
            )
        except ObjectRefError as error:
            raise rejected(
                ("body", "object_distribution", "objects", error.index, "id"), str(error), error.object_id
            ) from error

    def new_record(policy_id: str) -> PolicyRecord:
        return PolicyRecord(policy_id=policy_id, tenant=tenant, status="queued", spec=spec, created_at=now())

    record, _ = ctx.runs(POLICY).create(tenant, new_record)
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
        record = ctx.runs(POLICY).owned(tenant, policy_id)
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
    return _view(ctx.runs(POLICY).get(tenant, policy_id))
