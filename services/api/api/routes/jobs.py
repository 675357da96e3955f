"""Generation jobs: create (idempotent with ``Idempotency-Key``), inspect, list, cancel."""

from __future__ import annotations

import hashlib
import inspect
import json
from collections.abc import Callable, Coroutine
from typing import Annotated, Any

from dexfactory.datasets.embedded import REJECTED_SUFFIX
from dexfactory.datasets.spec import GenerationSpec, spec_json_digest
from dexfactory.jobs.admission import dataset_in_store, find_job, stage, staged_job_ids, unstage_cancelled
from dexfactory.jobs.locks import transition_lock
from dexfactory.jobs.progress import (
    is_finalizing,
    mark_cancelled,
    progress_from_store,
    read_shard_states,
    save_ended,
    shard_errors,
    summarize,
)
from dexfactory.jobs.record import (
    TERMINAL_STATES,
    JobNotFoundError,
    JobRecord,
    JobState,
    new_resource_id,
    now,
)
from dexfactory.model_json import model_json
from dexfactory.rl.checkpoints import DEFAULT_POLICY_ID, REFERENCE, policy_mismatch, shipped_record
from fastapi import APIRouter, Header, HTTPException, Path, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from pydantic import ValidationError

from services.api.api.deps import ContextDep, TenantDep, api_key_auth, get_context
from services.api.context import JobLookup, ServiceContext
from services.api.models import UNREADABLE_BODY, ErrorMessage, Job, JobList
from services.api.pagination import page

router = APIRouter(prefix="/jobs", tags=["jobs"])

JOB_ID = r"^job-[0-9a-f]{12}-[0-9a-f]{8}$"
JobIdPath = Annotated[str, Path(pattern=JOB_ID, description="a job id, as POST /jobs returned it")]
#: Longest dataset id (``DATASET_ID``); a ``keep_rejected`` job's id must leave room for ``REJECTED_SUFFIX``.
MAX_DATASET_ID_LENGTH = 63
IDEMPOTENCY_KEY_HEADER = "Idempotency-Key"
IDEMPOTENCY_KEY_MIN_LENGTH, IDEMPOTENCY_KEY_MAX_LENGTH = 1, 255


def _invalid(field: str | tuple[str, ...], message: str, value: object, where: str = "body") -> RequestValidationError:
    """A 422 shaped like pydantic's own, for what only the server can check (limits, ownership, reuse)."""
    loc = (where, *((field,) if isinstance(field, str) else field))
    return RequestValidationError([{"loc": loc, "msg": message, "type": "value_error", "input": value}])


def job_view(ctx: ServiceContext, record: JobRecord, *, fresh: bool = False, lookup: JobLookup | None = None) -> Job:
    """The job as a client sees it: durable record plus live progress (``running`` is derived here).
    ``fresh``: the job was created by this request, so there is no progress to look up yet; ``lookup``:
    the record came from ``ctx.job`` with the job's shard states."""
    state = record.state
    if state in TERMINAL_STATES and record.progress is not None:
        progress, errors = record.progress, record.errors
    elif fresh:
        progress, errors = summarize(record, {}), []
    else:
        states = lookup.states if lookup is not None else read_shard_states(ctx.redis, record.job_id)
        if not states and not (lookup is not None and lookup.redis_complete):  # Redis lost: ask the store
            states = progress_from_store(ctx.store, record)
        progress, errors = summarize(record, states), record.errors or shard_errors(states)
        if state == JobState.queued and states:
            state = JobState.running
    return Job(
        job_id=record.job_id,
        state=state,
        dataset_id=record.spec.dataset.id,
        spec=record.spec,
        progress=progress,
        result=record.result,
        errors=errors,
        idempotency_key=record.idempotency_key,
        created_at=record.created_at,
        updated_at=record.updated_at,
    )


def _owned_job(ctx: ServiceContext, tenant: str, job_id: str) -> JobLookup:
    try:
        lookup = ctx.job(job_id)
    except JobNotFoundError:
        lookup = None
    if lookup is None or lookup.record.tenant != tenant:  # another tenant's job does not exist for this one
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no job {job_id!r}")
    return lookup


async def _check_limits(ctx: ServiceContext, tenant: str, spec: GenerationSpec) -> None:
    s = ctx.settings
    if spec.num_trajectories > s.max_trajectories:
        raise _invalid(
            "num_trajectories",
            f"num_trajectories must be at most {s.max_trajectories} (this server's limit), got {spec.num_trajectories}",
            spec.num_trajectories,
        )
    if spec.num_shards > s.max_shards_per_job:
        raise _invalid(
            "shard_size",
            f"{spec.num_trajectories} trajectories in shards of {spec.shard_size} make {spec.num_shards} shards; "
            f"at most {s.max_shards_per_job} are allowed: raise shard_size to at least "
            f"{-(-spec.num_trajectories // s.max_shards_per_job)}",
            spec.shard_size,
        )
    if spec.policy != REFERENCE:
        _check_policy(tenant, spec.policy, spec, await ctx.policy_record(spec.policy))
    _check_dataset_id(spec)


def _check_dataset_id(spec: GenerationSpec) -> None:
    dataset_id = spec.dataset.id
    if dataset_id.endswith(REJECTED_SUFFIX):
        raise _invalid(
            ("dataset", "id"),
            f"dataset ids ending in {REJECTED_SUFFIX!r} are reserved for the rejected episodes of keep_rejected jobs "
            f"(a job of dataset 'x' with keep_rejected writes them to 'x{REJECTED_SUFFIX}'): pick another id",
            dataset_id,
        )
    longest = MAX_DATASET_ID_LENGTH - len(REJECTED_SUFFIX)
    if spec.keep_rejected and len(dataset_id) > longest:
        raise _invalid(
            ("dataset", "id"),
            f"with keep_rejected the dataset id may have at most {longest} characters (the rejected episodes go "
            f"to '<id>{REJECTED_SUFFIX}', which must be a valid id too), got {len(dataset_id)}",
            dataset_id,
        )


def _dataset_exists(dataset_id: str) -> HTTPException:
    return HTTPException(
        status.HTTP_409_CONFLICT,
        f"dataset {dataset_id!r} already exists; set dataset.append=true to add to it, or pick another id",
    )


def _check_policy(tenant: str, policy_id: str, spec: GenerationSpec, record: dict[str, Any] | None) -> None:
    """The policy exists for this tenant and has finished training, from its record in the store alone (the
    checkpoint itself is fetched by the workers that generate with it)."""
    shipped = shipped_record() if record is None and policy_id == DEFAULT_POLICY_ID else None
    if shipped is not None:
        # The shipped default has no record in the store: it belongs to everyone and is trained.
        problem = policy_mismatch(shipped, spec.scene.hand, spec.timing)
        if problem:
            raise _invalid("policy", f"policy {policy_id!r} cannot generate this job: {problem}", policy_id)
        return
    if not isinstance(record, dict) or record.get("tenant") not in {None, tenant}:
        raise _invalid("policy", f"no policy {policy_id!r}; use 'reference' or the id of a trained policy", policy_id)
    if record.get("status") != "succeeded" or not record.get("checkpoint"):
        raise _invalid(
            "policy", f"policy {policy_id!r} is {record.get('status')!r}, not ready to generate with", policy_id
        )
    problem = policy_mismatch(record, spec.scene.hand, spec.timing)
    if problem:
        raise _invalid("policy", f"policy {policy_id!r} cannot generate this job: {problem}", policy_id)


def _idempotency_slot(tenant: str, key: str) -> str:
    return f"dexfactory:idempotency:{tenant}:{hashlib.sha256(key.encode()).hexdigest()}"


def _replayed_view(ctx: ServiceContext, tenant: str, key: str, digest: str, claimed: dict[str, Any]) -> Job:
    """The job an Idempotency-Key already names (blocking: reads the store)."""
    if claimed["request_hash"] != digest:
        raise _invalid(
            IDEMPOTENCY_KEY_HEADER,
            f"Idempotency-Key {key!r} was already used with a different request body (job {claimed['job_id']}); "
            "use a new key for a new job",
            key,
            where="header",
        )
    try:  # the claim and the staged record were written in one step: the job is there
        return job_view(ctx, find_job(ctx.redis, ctx.store, claimed["job_id"]))
    except JobNotFoundError:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            f"Idempotency-Key {key!r} names job {claimed['job_id']}, which no longer exists; use a new key",
        ) from None


class CreateJobRoute(APIRoute):
    """POST /jobs's route. A request in the usual form (``Content-Type: application/json``, a JSON body
    that validates as a spec, a well-formed Idempotency-Key if any) goes to ``create_job`` directly, in the
    order FastAPI's own handler would take the same steps (body parsed, then the API key, then the body
    and header validated); any other request, and every request while dependency overrides are set, takes
    FastAPI's handler, so each error reads exactly as FastAPI writes it.

    Why: the route is the one clients call flat out, and FastAPI's per-request dependency solving was a
    fifth of its work (callgrind, in-process: 1.83 M instructions per POST, 1.48 M without). ``create_job``'s
    parameters and their declarations stay the API's contract and its OpenAPI schema."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        standard = super().get_route_handler()
        params = set(inspect.signature(self.endpoint).parameters)
        if params != {"spec", "tenant", "ctx", "idempotency_key"}:  # a new parameter needs FastAPI's solving
            raise RuntimeError(f"CreateJobRoute passes spec, tenant, ctx and idempotency_key, not {sorted(params)}")

        async def handler(request: Request) -> Response:
            if request.app.dependency_overrides or request.headers.get("content-type") != "application/json":
                return await standard(request)
            try:
                body = json.loads(await request.body())
            except Exception:  # unreadable: FastAPI's 400, or its 422 naming where the JSON breaks
                return await standard(request)
            tenant = await api_key_auth(request)  # its 401 is the one FastAPI's solving would raise
            key = request.headers.get(IDEMPOTENCY_KEY_HEADER)
            if key is not None and not IDEMPOTENCY_KEY_MIN_LENGTH <= len(key) <= IDEMPOTENCY_KEY_MAX_LENGTH:
                return await standard(request)
            try:
                spec = GenerationSpec.model_validate(body)  # as FastAPI validates a body: from the parsed JSON
            except ValidationError:
                return await standard(request)
            response: Response = await self.endpoint(
                spec=spec, tenant=tenant, ctx=await get_context(request), idempotency_key=key
            )
            return response

        return handler


async def create_job(
    spec: GenerationSpec,
    tenant: TenantDep,
    ctx: ContextDep,
    idempotency_key: Annotated[
        str | None,
        Header(
            alias=IDEMPOTENCY_KEY_HEADER,
            min_length=IDEMPOTENCY_KEY_MIN_LENGTH,
            max_length=IDEMPOTENCY_KEY_MAX_LENGTH,
            description="the same key and body return the same job; the same key with another body is a 422",
        ),
    ] = None,
) -> Response:
    """Queue ``num_trajectories`` accepted grasp demonstrations from p(z) and p(φ) into a dataset.

    The job is split into shards on the ``sim`` queue; a finalize step writes the dataset's manifest. The
    job is staged in Redis and admitted (made durable and queued) in the background, within milliseconds;
    GET and cancel see it at once.
    """
    spec_json = spec.model_dump_json()  # serialized once: for the digest, the staged record and the 202
    digest = spec_json_digest(spec_json)
    slot = None
    if idempotency_key is not None:
        slot = _idempotency_slot(tenant, idempotency_key)
        existing = await ctx.aredis.get(slot)
        if existing is not None:
            claimed = json.loads(existing)
            view = await run_in_threadpool(_replayed_view, ctx, tenant, idempotency_key, digest, claimed)
            return _accepted(view, replayed=True)
    await _check_limits(ctx, tenant, spec)
    t = now()
    record = JobRecord(
        job_id=new_resource_id("job"),
        tenant=tenant,
        spec=spec,
        request_hash=digest,
        idempotency_key=idempotency_key,
        created_at=t,
        updated_at=t,
    )
    claim = None
    if slot is not None:
        claim = (slot, json.dumps({"job_id": record.job_id, "request_hash": digest}), ctx.settings.idempotency_ttl_s)
    check = not spec.dataset.append
    staging = await stage(
        ctx.staging, record, ctx.settings.progress_ttl_s, claim, check_dataset=check, spec_json=spec_json
    )
    if staging.outcome == "unknown":  # the dataset index is being rebuilt after a Redis loss
        if await dataset_in_store(lambda: ctx.store, tenant, spec.dataset.id):
            raise _dataset_exists(spec.dataset.id)
        staging = await stage(
            ctx.staging, record, ctx.settings.progress_ttl_s, claim, check_dataset=False, spec_json=spec_json
        )
    if staging.outcome == "exists":
        raise _dataset_exists(spec.dataset.id)
    if staging.claim is not None:  # lost a race to another request with this key
        claimed = json.loads(staging.claim)
        view = await run_in_threadpool(_replayed_view, ctx, tenant, idempotency_key or "", digest, claimed)
        return _accepted(view, replayed=True)
    ctx.metrics.jobs_created.inc()
    return _accepted(job_view(ctx, record, fresh=True), replayed=False, spec_json=spec_json)


router.add_api_route(
    "",
    create_job,
    methods=["POST"],
    route_class_override=CreateJobRoute,
    operation_id="create_job",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=Job,
    summary="Create a generation job",
    responses={
        **UNREADABLE_BODY,
        401: {"model": ErrorMessage},
        409: {"model": ErrorMessage, "description": "the dataset exists (and append is false)"},
    },
)


def _accepted(job: Job, *, replayed: bool, spec_json: str | None = None) -> Response:
    """The 202, serialized here: the view is built from validated models, so FastAPI's validation of the
    returned value against ``response_model`` (the spec's validators again) would only cost time.
    ``spec_json``: the job's spec, serialized already."""
    headers = {"Idempotent-Replayed": "true"} if replayed else None
    body = job.model_dump_json(by_alias=True) if spec_json is None else model_json(job, spec=spec_json)
    return Response(body, status.HTTP_202_ACCEPTED, headers=headers, media_type="application/json")


@router.get("", operation_id="list_jobs", summary="List jobs", responses={401: {"model": ErrorMessage}})
def list_jobs(
    tenant: TenantDep,
    ctx: ContextDep,
    state: Annotated[JobState | None, Query(description="only jobs in this state")] = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    cursor: Annotated[str | None, Query(pattern=JOB_ID, description="next_cursor of the previous page")] = None,
) -> JobList:
    """The tenant's jobs, newest first."""

    def load(job_id: str) -> Job | None:
        try:
            lookup = ctx.job(job_id)
        except JobNotFoundError:
            return None
        view = job_view(ctx, lookup.record, lookup=lookup)
        return view if state is None or view.state == state else None

    staged = staged_job_ids(ctx.redis, tenant)
    items, next_cursor = page(ctx.store, tenant, "jobs", limit=limit, cursor=cursor, load=load, also=staged)
    return JobList(items=items, next_cursor=next_cursor)


@router.get(
    "/{job_id}",
    operation_id="get_job",
    summary="Get a job and its progress",
    responses={401: {"model": ErrorMessage}, 404: {"model": ErrorMessage}},
)
def get_job(job_id: JobIdPath, tenant: TenantDep, ctx: ContextDep) -> Job:
    lookup = _owned_job(ctx, tenant, job_id)
    return job_view(ctx, lookup.record, lookup=lookup)


@router.post(
    "/{job_id}/cancel",
    operation_id="cancel_job",
    summary="Cancel a job",
    responses={
        401: {"model": ErrorMessage},
        404: {"model": ErrorMessage},
        409: {"model": ErrorMessage, "description": "the job has already ended, or is being finalized"},
    },
)
def cancel_job(job_id: JobIdPath, tenant: TenantDep, ctx: ContextDep) -> Job:
    """Remove the job's pending shards; running shards stop after their current rollout. Finished shards
    stay in the store, but no dataset is written. Once the finalize step has started writing the dataset the
    job can no longer be cancelled (409): it ends on its own."""
    record = _owned_job(ctx, tenant, job_id).record
    if record.state in TERMINAL_STATES:
        raise HTTPException(status.HTTP_409_CONFLICT, f"job {job_id} has already {record.state.value}")
    with transition_lock(ctx.redis, job_id):  # the finalize step takes it too before it starts writing
        record = find_job(ctx.redis, ctx.store, job_id)  # uncached: the record as it is now
        if record.state in TERMINAL_STATES:
            raise HTTPException(status.HTTP_409_CONFLICT, f"job {job_id} has already {record.state.value}")
        if is_finalizing(ctx.redis, job_id):
            raise HTTPException(
                status.HTTP_409_CONFLICT,
                f"job {job_id} is being finalized (its dataset is being written) and can no longer be cancelled; "
                "it ends on its own",
            )
        states = read_shard_states(ctx.redis, job_id)
        cancelled = record.with_state(
            JobState.cancelled, progress=summarize(record, states), errors=shard_errors(states)
        )
        ttl_s = ctx.settings.progress_ttl_s
        if unstage_cancelled(ctx.redis, ctx.store, cancelled, ttl_s):  # never admitted: nothing on the queue
            mark_cancelled(ctx.redis, job_id, ttl_s)
        else:
            ctx.queue.cancel(record)
            save_ended(ctx.store, ctx.redis, cancelled, ttl_s)
    ctx.metrics.jobs_cancelled.inc()
    return job_view(ctx, cancelled)
