"""Admission of generation jobs: POST /jobs answers from Redis alone; an admitter makes each job durable and
queues it; a reconciler re-queues what a lost Redis, a lost admitter or a lost worker left behind.

Why: every object-store call costs milliseconds (tens at S3's tail), and a POST that waited for three of them
could not answer 32 concurrent clients within 25 ms. So POST stages the validated record in Redis, claiming
its Idempotency-Key in the same atomic step, and returns 202. The admitter writes the record and the
tenant's index entry to the store, *then* enqueues the shards and the finalize job, so a queued shard still
always finds its job in the store. GET, cancel and the listing see a staged job at
once; it is usually admitted milliseconds later. While a burst of POSTs arrives, admission waits (up to
``admission_defer_s``) and the burst waits in Redis: on a shared host, admitting would take the CPU the API
needs to answer it (``Admitter.admit_next``).

The admitter runs as its own process (``python -m services.api.admitter``, as ``make up`` and compose run it)
or as a thread of each API process (``admit_in_api``, the default, so a lone API serves on its own).
Several admitters share the staged list safely. The reconciler runs every ``reconcile_interval_s`` in one
admitter at a time, on a thread beside admission:
- Redis lost (the ``EPOCH`` key is gone), or gone back in time (fewer ``ADMISSIONS`` than the store saw at
  the last pass, or, after a restart, a job POSTed in the last ``RECENT_JOBS_S`` that the store holds and
  Redis does not know): it rebuilds the set of active jobs and the dataset index from the store's tenant markers,
  and every job the store still shows as queued is submitted again, minus the shards the store says are done.
- An admitter that died mid-admission: its staged jobs go back on the staged list.
- A finalize step that ended without ending its job (its worker was killed on the last try): the job is
  submitted again, at most ``max_recoveries`` times, then failed with that reason.

What Redis holds only until admission (staged jobs) is lost with Redis: the window is the admitter's delay.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import anyio.to_thread
from pydantic import ValidationError
from redis import Redis
from redis.exceptions import ResponseError
from rq.exceptions import NoSuchJobError
from rq.job import Job

from dexfactory.datasets import layout
from dexfactory.jobs.batched_eval import BatchedEval
from dexfactory.jobs.locks import renewed_lock, transition_lock
from dexfactory.jobs.progress import (
    ended_key,
    mark_ended,
    progress_from_store,
    save_ended,
    write_shard_states,
)
from dexfactory.jobs.queue import FINALIZE_ENDED, JobQueue, finalize_task_id
from dexfactory.jobs.record import (
    TERMINAL_STATES,
    JobNotFoundError,
    JobRecord,
    JobState,
    load_job,
    resource_id_floor,
    save_job,
)
from dexfactory.model_json import model_json
from dexfactory.settings import Settings
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

log = logging.getLogger(__name__)

STAGED = "dexfactory:admission:staged"  # job ids waiting for an admitter (LPUSH; taken from the right)
ADMITTING = "dexfactory:admission:admitting"  # job id → Unix time an admitter took it
REJECTED = "dexfactory:admission:rejected"  # job id → a staged record no admitter can read, and why
ACTIVE = "dexfactory:jobs:active"  # admitted jobs not yet seen ended: the reconciler's worklist
EPOCH = "dexfactory:epoch"  # exists once this Redis' state was rebuilt from the store; its value names the rebuild
ADMISSIONS = "dexfactory:admission:count"  # jobs admitted, ever: a Redis gone back in time shows fewer
RECONCILE_LOCK = "dexfactory:lock:reconcile"
#: Seconds the reconcile lock lives without renewal: a pass renews it however long it takes; a dead one frees
#: it within this.
RECONCILE_LOCK_S = 60
#: Seconds back (by job id, i.e. POST time) the first pass after a Redis restart looks for jobs the store
#: holds and Redis forgot.
RECENT_JOBS_S = 3600

# One round trip for POST /jobs: the dataset check, the Idempotency-Key claim and the staging, atomically.
# KEYS: staged record, staged list, the tenant's staged set, EPOCH, the tenant's dataset index[, key slot]
# ARGV: record, job id, ttl, dataset id, check the dataset ('1' or '0')[, claim, claim ttl]
_STAGE = """
if ARGV[5] == '1' then
  if redis.call('EXISTS', KEYS[4]) == 0 then return {'unknown'} end
  if redis.call('SISMEMBER', KEYS[5], ARGV[4]) == 1 then return {'exists'} end
end
if #KEYS == 6 then
  local held = redis.call('GET', KEYS[6])
  if held then return {'claimed', held} end
  redis.call('SET', KEYS[6], ARGV[6], 'EX', ARGV[7])
end
redis.call('SET', KEYS[1], ARGV[1], 'EX', ARGV[3])
redis.call('LPUSH', KEYS[2], ARGV[2])
redis.call('SADD', KEYS[3], ARGV[2])
return {'staged'}
"""


# Take the oldest staged job and note when, in one step: a job is always on the list or noted as taken.
# Nothing while the list is longer than ARGV[2] (POSTs are arriving: BurstWatch).
# KEYS: staged list, ADMITTING; ARGV: now (Unix s), a length (-1: take in any case).
# Returns the job id (or false) and the list's length before.
_TAKE = """
local staged = redis.call('LLEN', KEYS[1])
if staged == 0 or (tonumber(ARGV[2]) >= 0 and staged > tonumber(ARGV[2])) then return {false, staged} end
local job_id = redis.call('RPOP', KEYS[1])
redis.call('HSET', KEYS[2], job_id, ARGV[1])
return {job_id, staged}
"""
#: Seconds an idle admitter waits before it looks at the staged list again.
IDLE_POLL_S = 0.02


@dataclass
class BurstWatch:
    """Whether admission should wait, told from the staged list's length at an admitter's successive looks.

    A burst starts when a look finds the list grown (POSTs are arriving) and lasts until a look finds the
    list empty. For its first ``defer_s`` a look takes a job only if the list has not grown since the last
    look (POSTs paused); after that every look takes one. So waiting adds at most ``defer_s`` to any job's
    time on the list, however the POSTs come. Growth is counted net of other admitters' takes: beside
    them an admitter yields less. Times in monotonic seconds."""

    defer_s: float
    last_length: int | None = None  # the list's length after the last look
    burst_since: float | None = None  # when the current burst started (None: none)
    empty_handed_at: float = 0.0  # when a look last took nothing

    def wait_s(self, now: float) -> float:
        """How long to wait before the next look. A look after an empty-handed one comes a poll interval
        later, or "not grown since the last look" could mean "no POST in a microsecond" (a call that ended
        at its deadline is followed by the next at once)."""
        return max(0.0, self.empty_handed_at + IDLE_POLL_S - now)

    def take_up_to(self, now: float) -> int:
        """The length above which a look takes nothing (-1: take in any case)."""
        waiting = self.burst_since is None or now - self.burst_since < self.defer_s
        return self.last_length if self.last_length is not None and self.defer_s > 0 and waiting else -1

    def saw(self, now: float, length: int, took: bool) -> None:
        """Note a look: the list's ``length`` before it, and whether it took a job."""
        if length == 0:
            self.burst_since = None
        elif self.burst_since is None and self.last_length is not None and length > self.last_length:
            self.burst_since = now
        self.last_length = length - took
        if not took:
            self.empty_handed_at = now


@dataclass(frozen=True)
class Staging:
    """What ``stage`` did. ``outcome``: ``staged``; ``exists`` (the dataset exists: nothing staged);
    ``unknown`` (the dataset index is being rebuilt after a Redis loss: ask the store, then stage without
    the check); ``claimed`` (the Idempotency-Key names another job, in ``claim``: nothing staged)."""

    outcome: Literal["staged", "exists", "unknown", "claimed"]
    claim: bytes | None = None


def staged_key(job_id: str) -> str:
    return f"dexfactory:job:{job_id}:staged"


def tenant_staged_key(tenant: str) -> str:
    """The tenant's staged job ids, so that GET /jobs lists a job the moment POST returns."""
    return f"dexfactory:admission:staged:{tenant}"


def staged_job_ids(redis: Redis, tenant: str) -> set[str]:
    return {m.decode() for m in redis.smembers(tenant_staged_key(tenant))}  # type: ignore[union-attr]


def recoveries_key(job_id: str) -> str:
    return f"dexfactory:job:{job_id}:recoveries"


def datasets_key(tenant: str) -> str:
    """The tenant's dataset ids (an index of ``tenants/<tenant>/datasets/``, rebuilt after a Redis loss)."""
    return f"dexfactory:datasets:{tenant}"


async def stage(
    redis: BatchedEval,
    record: JobRecord,
    ttl_s: int,
    claim: tuple[str, str, int] | None = None,
    *,
    check_dataset: bool,
    spec_json: str,
) -> Staging:
    """Stage a new job for admission in one atomic step, with its Idempotency-Key claim ``(slot, claim,
    ttl_s)`` and, with ``check_dataset``, only if its dataset does not exist yet (the Redis index).
    ``spec_json``: the record's spec, serialized already (``record.spec.model_dump_json()``)."""
    keys = [
        staged_key(record.job_id), STAGED, tenant_staged_key(record.tenant), EPOCH,
        datasets_key(record.tenant),
    ]  # fmt: skip
    args: list[bytes | str | int] = [
        model_json(record, spec=spec_json), record.job_id, ttl_s, record.spec.dataset.id,
        "1" if check_dataset else "0",
    ]  # fmt: skip
    if claim is not None:
        keys.append(claim[0])
        args += [claim[1], claim[2]]
    reply = await redis.eval(_STAGE, keys, args)
    outcome = reply[0].decode()
    return Staging(outcome, reply[1] if outcome == "claimed" else None)


async def dataset_in_store(open_store: Callable[[], ObjectStore], tenant: str, dataset_id: str) -> bool:
    """Whether the tenant's dataset exists, asked of the store (while the Redis index is rebuilt). All on a
    worker thread, ``open_store`` included: the first use of a store opens it, which talks to the store."""
    manifest = layout.dataset_prefix(layout.tenant_dataset_id(tenant, dataset_id)) + layout.MANIFEST_PATH
    return bool(await anyio.to_thread.run_sync(lambda: open_store().exists(manifest)))


def find_job(redis: Redis, store: ObjectStore, job_id: str) -> JobRecord:
    """A job's record: the staged one until it is admitted, then the store's."""
    raw = redis.get(staged_key(job_id))
    if raw is not None:
        return JobRecord.model_validate_json(raw)
    return load_job(store, job_id)


def unstage_cancelled(redis: Redis, store: ObjectStore, record: JobRecord, ttl_s: int) -> bool:
    """Cancel a job that is still staged (call under its transition lock): its cancelled record goes to the
    store, marked ended, and it will never be admitted. False when it was admitted meanwhile."""
    if not redis.exists(staged_key(record.job_id)):
        return False
    save_ended(store, redis, record, ttl_s)
    store.put_json(layout.tenant_marker_key(record.tenant, "jobs", record.job_id), {"job_id": record.job_id})
    _unstage(redis, record)
    return True


def _unstage(redis: Redis, record: JobRecord) -> None:
    """The store has the job (and its tenant marker) now: drop the staged copy."""
    pipe = redis.pipeline(transaction=False)
    pipe.delete(staged_key(record.job_id))
    pipe.srem(tenant_staged_key(record.tenant), record.job_id)
    pipe.execute()


def index_dataset(redis: Redis, tenant: str, dataset_id: str) -> None:
    redis.sadd(datasets_key(tenant), dataset_id)


class Admitter:
    """Admits staged jobs, and reconciles, on background threads (``start`` / ``stop``) or in the calling
    thread (``run``). Reconciliation has a thread of its own: after a Redis loss a pass re-queues every
    active job from the store (minutes with thousands), and new jobs keep being admitted meanwhile."""

    def __init__(
        self, redis: Redis, store: ObjectStore | Callable[[], ObjectStore], queue: JobQueue, settings: Settings
    ) -> None:
        """``store`` may be a function that opens it: the API opens its store on first use."""
        self.redis, self.queue, self.settings = redis, queue, settings
        self._store = store
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bursts = BurstWatch(settings.admission_defer_s)

    @property
    def store(self) -> ObjectStore:
        return self._store() if callable(self._store) else self._store

    # -- the threads ------------------------------------------------------------------------------------
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="dexfactory-admitter", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def run(self) -> None:
        """Admit until ``stop``, with a reconciler thread beside (the thread's body, or a process's main loop)."""
        reconciler = threading.Thread(target=self._reconcile_until_stopped, name="dexfactory-reconciler", daemon=True)
        reconciler.start()
        try:
            self._keep_trying(lambda: self.admit_next(timeout_s=0.5, yield_to_bursts=True), "admission")
        finally:
            reconciler.join(timeout=10)

    def _reconcile_until_stopped(self) -> None:
        def one_pass() -> None:
            self.reconcile()
            self._stop.wait(self.settings.reconcile_interval_s)

        self._keep_trying(one_pass, "reconciliation")

    def _keep_trying(self, step: Callable[[], object], what: str) -> None:
        while not self._stop.is_set():
            try:
                step()
            except Exception:  # Redis or the store down: keep trying, the staged jobs wait in Redis
                log.exception("%s failed; retrying", what)
                self._stop.wait(1.0)

    # -- admission --------------------------------------------------------------------------------------
    def admit_next(self, timeout_s: float = 0.0, *, yield_to_bursts: bool = False) -> str | None:
        """Take one staged job and admit it; None when none was taken within ``timeout_s``.

        ``yield_to_bursts`` (the admission thread's way): while POSTs keep arriving, take none until they
        pause for a look (``IDLE_POLL_S``), for up to ``admission_defer_s`` from the burst's start; then take
        one at every look until the list is empty (``BurstWatch``). With it a call may return up to
        ``IDLE_POLL_S`` after ``timeout_s``. Why: while the API answers a burst, admission competes with it
        for the CPU (about 10 ms a job on 2 cores with moto, half of it in moto at normal priority), and it
        cannot keep up anyway (~100 jobs/s against thousands of POSTs/s); the burst waits in Redis."""
        deadline = time.monotonic() + timeout_s
        while True:
            raw = self._take(yield_to_bursts)
            if raw is not None or time.monotonic() >= deadline or self._stop.is_set():
                break
            time.sleep(IDLE_POLL_S)
        if raw is None:
            return None
        job_id = raw.decode() if isinstance(raw, bytes) else str(raw)
        try:
            self.admit(job_id)
        except Exception:
            # Back on the list for the next try (the reconciler also returns it if this process dies here).
            self.redis.lpush(STAGED, job_id)
            raise
        finally:
            self.redis.hdel(ADMITTING, job_id)
        return job_id

    def _take(self, yield_to_bursts: bool) -> bytes | None:
        """The oldest staged job; with ``yield_to_bursts``, none while ``BurstWatch`` says to wait."""
        if not yield_to_bursts:
            raw, _ = self.redis.eval(_TAKE, 2, STAGED, ADMITTING, time.time(), -1)
            return raw  # type: ignore[no-any-return]
        time.sleep(self._bursts.wait_s(time.monotonic()))
        now = time.monotonic()
        raw, length = self.redis.eval(_TAKE, 2, STAGED, ADMITTING, time.time(), self._bursts.take_up_to(now))
        self._bursts.saw(now, int(length), took=raw is not None)
        return raw  # type: ignore[no-any-return]

    def admit(self, job_id: str) -> bool:
        """Make one staged job durable, then queue it. Idempotent: an admitted or cancelled job is skipped,
        and queueing again after a failure adds only what is missing."""
        with transition_lock(self.redis, job_id):  # a cancel of a staged job takes it too
            raw = self.redis.get(staged_key(job_id))
            if raw is None:
                return False
            try:
                record = JobRecord.model_validate_json(raw)
            except ValidationError as exc:
                self._reject(job_id, raw, exc)
                return False
            self.redis.sadd(ACTIVE, job_id)
            save_job(self.store, record)  # durable first: a queued shard always finds its job
            self.store.put_json(layout.tenant_marker_key(record.tenant, "jobs", job_id), {"job_id": job_id})
            self.queue.submit(record)
            _unstage(self.redis, record)
            self.redis.incr(ADMISSIONS)
        return True

    def _reject(self, job_id: str, raw: bytes | str, exc: ValidationError) -> None:
        """Set aside a staged record this admitter cannot read (an API of another code version wrote it?):
        retrying cannot help, and each failed try would cost every other staged job a second's wait. The
        record stays in ``REJECTED`` for an operator."""
        log.error("staged job %s has an unreadable record; set aside in %s: %s", job_id, REJECTED, exc)
        try:
            tenant = json.loads(raw).get("tenant")
        except (ValueError, AttributeError):
            tenant = None
        pipe = self.redis.pipeline(transaction=True)
        text = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
        pipe.hset(REJECTED, job_id, json.dumps({"record": text, "error": str(exc)}))
        pipe.delete(staged_key(job_id))
        if isinstance(tenant, str):
            pipe.srem(tenant_staged_key(tenant), job_id)
        pipe.execute()

    # -- reconciliation ---------------------------------------------------------------------------------
    def reconcile(self) -> dict[str, int]:
        """One pass (skipped while another process holds the reconcile lock). Returns what it did."""
        done = {"rebuilt": 0, "restaged": 0, "resubmitted": 0, "failed": 0}
        with renewed_lock(self.redis, RECONCILE_LOCK, RECONCILE_LOCK_S, wait_s=0) as held:
            if not held:  # another admitter's pass is running
                return done
            checkpoint = self._checkpoint()
            seen = None if checkpoint is None else int(checkpoint["count"])
            redis_run = self._redis_run_id()
            rebuilt_before = bool(self.redis.exists(EPOCH))
            went_back = seen is not None and self._went_back(seen, rebuilt_before)
            seen_run = None if checkpoint is None else checkpoint.get("redis_run_id")
            restarted = None not in (redis_run, seen_run) and redis_run != seen_run
            if not went_back and restarted and rebuilt_before:
                went_back = self._forgot_recent_jobs()  # only then can it have lost its last writes
            if went_back:  # until rebuilt, POST /jobs asks the store whether a dataset exists
                self.redis.delete(EPOCH)
            lost = went_back or not rebuilt_before
            if lost:
                done["rebuilt"] = self._rebuild()
            done["restaged"] = self._restage_abandoned()
            active = sorted(m.decode() for m in self.redis.smembers(ACTIVE))  # type: ignore[union-attr]
            for job_id in self._needing_check(active):
                try:
                    outcome = self._check(job_id)
                except Exception:  # one job's trouble (a bad record, a store hiccup) must not stop the pass
                    log.exception("reconciling job %s failed; next pass tries again", job_id)
                    outcome = None
                if outcome:
                    done[outcome] += 1
            if lost:  # from now on Redis' dataset index and shard states are complete again
                self.redis.set(EPOCH, time.time())
            now_seen = {"count": int(self.redis.get(ADMISSIONS) or 0), "redis_run_id": redis_run}
            if now_seen != checkpoint:  # an idle factory's passes write nothing
                self.store.put_json(layout.ADMISSIONS_KEY, now_seen)
        if any(done.values()):
            log.warning("reconciled: %s", done)
        return done

    def _redis_run_id(self) -> str | None:
        """The Redis server's run id, which changes when it restarts or fails over (None where a server
        does not answer INFO: restarts then go unseen by this check)."""
        try:
            return str(self.redis.info("server")["run_id"])
        except (ResponseError, KeyError):
            return None

    def _checkpoint(self) -> dict[str, Any] | None:
        """What the last pass that saw a change wrote to the store (None before any): the admission count
        and the run id of the Redis it counted in."""
        try:
            checkpoint: dict[str, Any] = self.store.get_json(layout.ADMISSIONS_KEY)
        except ObjectNotFoundError:
            return None
        return checkpoint

    def _went_back(self, seen: int, rebuilt_before: bool) -> bool:
        """Whether Redis holds fewer admissions than the store ``seen``: it went back in time (restored from
        an older snapshot, or an AOF that lost its last writes) while keeping its epoch, and may lack jobs
        admitted since. Its count is then raised to the store's, so the next pass does not see the same
        regression again. Jobs admitted after the last pass and lost with Redis do not show in the count (the
        first pass after a restart looks for them: ``_forgot_recent_jobs``). ``rebuilt_before``: whether the
        pass found the epoch key (a Redis that lost it is rebuilt anyway: no warning)."""
        count = int(self.redis.get(ADMISSIONS) or 0)
        if count >= seen:
            return False
        if rebuilt_before:
            log.warning("Redis holds %d admissions, the store saw %d: Redis went back in time; rebuilding", count, seen)
        self.redis.incrby(ADMISSIONS, seen - count)  # relative: admissions meanwhile still count
        return True

    def _forgot_recent_jobs(self) -> bool:
        """Whether the store holds a job POSTed in the last ``RECENT_JOBS_S`` that Redis knows nothing of
        (neither active nor ended): a restarted Redis lost its last writes (an AOF's last second, a snapshot
        taken after the last admission checkpoint), which the admission count cannot show. One listing of
        the store, after a restart only."""
        since = f"{layout.JOBS}{resource_id_floor('job', time.time() - RECENT_JOBS_S)}"
        suffix = "/" + layout.JOB_RECORD
        stored = [k.split("/")[1] for k in self.store.list(layout.JOBS, start_after=since) if k.endswith(suffix)]
        for job_id in self._unknown(stored):
            with transition_lock(self.redis, job_id):  # a staged job's cancel writes its record first, under it
                if self._unknown([job_id]):
                    log.warning(
                        "Redis knows nothing of job %s, which the store holds: it lost writes; rebuilding", job_id
                    )
                    return True
        return False

    def _unknown(self, job_ids: list[str]) -> list[str]:
        """Those of ``job_ids`` that are neither active nor ended in Redis."""
        pipe = self.redis.pipeline(transaction=False)
        for job_id in job_ids:
            pipe.sismember(ACTIVE, job_id)
            pipe.exists(ended_key(job_id))
        flags = pipe.execute()
        return [
            j for j, active, ended in zip(job_ids, flags[::2], flags[1::2], strict=True) if not active and not ended
        ]

    def _rebuild(self) -> int:
        """After a Redis loss: the dataset index and the active jobs, from the store's tenant markers."""
        jobs = 0
        pipe = self.redis.pipeline(transaction=False)
        for key in self.store.list("tenants/"):
            parts = key.split("/")  # tenants/<tenant>/<kind>/<id>
            if len(parts) != 4:
                continue
            _, tenant, kind, resource_id = parts
            if kind == "datasets":
                pipe.sadd(datasets_key(tenant), resource_id)
            elif kind == "jobs":
                pipe.sadd(ACTIVE, resource_id)  # ended ones are dropped by the first check
                jobs += 1
        pipe.execute()
        return jobs

    def _restage_abandoned(self) -> int:
        stale = time.time() - self.settings.admission_stale_s
        restaged = 0
        for job_id, since in self.redis.hgetall(ADMITTING).items():
            if float(since) < stale and self.redis.hdel(ADMITTING, job_id):
                self.redis.lpush(STAGED, job_id)
                restaged += 1
        return restaged

    def _needing_check(self, job_ids: list[str]) -> list[str]:
        """The active jobs this pass must check against the store, asked of Redis in a few round trips.

        Not those whose finalize job is still waiting or running: the common case, a healthy job, so a pass
        over thousands of queued jobs reads no records (it read every one, and admission waited on the
        pass). An ended job (its record is final) leaves the active set here."""
        pipe = self.redis.pipeline(transaction=False)
        for job_id in job_ids:
            pipe.exists(ended_key(job_id))
        ended = pipe.execute()
        finalizers = Job.fetch_many([finalize_task_id(j) for j in job_ids], connection=self.redis)
        needing, gone = [], []
        for job_id, is_ended, finalizer in zip(job_ids, ended, finalizers, strict=True):
            if is_ended:
                gone.append(job_id)
            elif finalizer is None or finalizer.get_status(refresh=False) in FINALIZE_ENDED:
                needing.append(job_id)
        if gone:
            self.redis.srem(ACTIVE, *gone)
        return needing

    def _check(self, job_id: str) -> str | None:
        """Resubmit or fail an active job whose queue entries were lost; drop an ended one."""
        with transition_lock(self.redis, job_id):
            # The finalize status first: RQ records it after finalize has saved the record, so a record read
            # afterwards is never older than the status says.
            try:
                status = Job.fetch(finalize_task_id(job_id), connection=self.redis).get_status(refresh=False)
            except NoSuchJobError:
                status = None  # Redis was lost, or the admitter died before queueing it
            try:
                record = load_job(self.store, job_id)
            except JobNotFoundError:
                self.redis.srem(ACTIVE, job_id)
                return None
            if record.state in TERMINAL_STATES:
                mark_ended(self.redis, job_id, self.settings.progress_ttl_s)  # in case its writer could not
                self.redis.srem(ACTIVE, job_id)
                return None
            if status is not None and status not in FINALIZE_ENDED:
                return None
            if status is not None:  # the finalize step ended without ending the record
                tries = int(self.redis.incr(recoveries_key(job_id)))
                self.redis.expire(recoveries_key(job_id), self.settings.progress_ttl_s)
                if tries > self.settings.max_recoveries:
                    error = (
                        f"the finalize step ended {status.value} without finishing the job "
                        f"{tries} times (its worker was lost?); giving up"
                    )
                    failed = record.with_state(JobState.failed, errors=[*record.errors, error])
                    save_ended(self.store, self.redis, failed, self.settings.progress_ttl_s)
                    self.redis.srem(ACTIVE, job_id)
                    return "failed"
            done = progress_from_store(self.store, record)
            write_shard_states(self.redis, job_id, done, self.settings.progress_ttl_s)
            self.queue.submit(record, skip_shards=frozenset(done))
            return "resubmitted"
