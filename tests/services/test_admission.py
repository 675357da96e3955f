"""The admitter's reconciler: what a lost Redis, a lost admitter or a lost finalize worker leaves behind is
queued again (real Redis and S3; the background thread is stopped so each pass runs when the test says)."""

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import dexfactory.jobs.admission as admission
import pytest
from dexfactory.datasets import layout
from dexfactory.jobs.admission import (
    _TAKE,
    ACTIVE,
    ADMISSIONS,
    ADMITTING,
    EPOCH,
    IDLE_POLL_S,
    REJECTED,
    STAGED,
    Admitter,
    BurstWatch,
    staged_key,
    tenant_staged_key,
)
from dexfactory.jobs.queue import JobQueue, finalize_task_id, shard_task_id
from dexfactory.jobs.record import new_resource_id
from dexfactory.settings import Settings
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from redis import Redis
from redis.exceptions import ResponseError
from rq import Queue
from rq.job import Job, JobStatus

from tests.services.conftest import admitted, auth, job_body


@pytest.fixture
def admitter(client: TestClient) -> Iterator[Admitter]:
    admitter: Admitter = client.app.state.context.admitter  # type: ignore[attr-defined]
    admitter.stop()
    yield admitter
    admitter.start()


def create(client: TestClient, admitter: Admitter, **body: Any) -> str:
    response = client.post("/jobs", json=job_body(**{"num_trajectories": 12, **body}), headers=auth())
    assert response.status_code == 202, response.text
    job_id: str = response.json()["job_id"]
    assert admitter.admit_next() == job_id
    return job_id


def queued_shards(redis: Redis) -> list[str]:
    return Queue("sim", connection=redis).job_ids


def test_after_a_redis_loss_queued_jobs_are_queued_again_minus_their_finished_shards(
    client: TestClient, admitter: Admitter, s3_store: S3Store, redis_db: Redis
) -> None:
    job_id = create(client, admitter)
    ended = create(client, admitter, dataset={"id": "other"})
    assert client.post(f"/jobs/{ended}/cancel", headers=auth()).json()["state"] == "cancelled"
    # Shard 1 had finished (its record is in the store) when Redis was lost.
    s3_store.put_json(layout.shard_record_key(job_id, 1), {"target": 4, "attempted": 5, "accepted": 4})
    redis_db.flushdb()
    assert queued_shards(redis_db) == []

    done = admitter.reconcile()
    assert done["rebuilt"] == 2 and done["resubmitted"] == 1
    assert queued_shards(redis_db) == [shard_task_id(job_id, 0), shard_task_id(job_id, 2)]
    finalize = Job.fetch(finalize_task_id(job_id), connection=redis_db)
    assert finalize.get_status() == JobStatus.DEFERRED
    assert redis_db.smembers(ACTIVE) == {job_id.encode()}  # the cancelled job was dropped
    # The job's progress survives too, from the store.
    progress = client.get(f"/jobs/{job_id}", headers=auth()).json()["progress"]
    assert progress["shards_done"] == 1 and progress["accepted"] == 4
    assert admitter.reconcile()["resubmitted"] == 0  # nothing more to do


def test_a_redis_gone_back_in_time_is_rebuilt_like_a_lost_one(
    client: TestClient, admitter: Admitter, redis_db: Redis
) -> None:
    """Redis restored from an older snapshot keeps its epoch, but lacks what came after: here the second
    job's admission. The admission count tells, and the pass queues that job again."""
    first = create(client, admitter)
    admitter.reconcile()  # the store now knows 1 admission
    snapshot = {k: redis_db.dump(k) for k in redis_db.keys("*")}
    second = create(client, admitter, dataset={"id": "after-the-snapshot"})
    admitter.reconcile()  # ... and now 2
    redis_db.flushdb()
    for key, value in snapshot.items():
        if value is not None:
            redis_db.restore(key, 0, value)
    assert redis_db.exists(EPOCH) and not redis_db.sismember(ACTIVE, second)
    assert queued_shards(redis_db) == [shard_task_id(first, i) for i in range(3)]

    done = admitter.reconcile()
    assert done["rebuilt"] == 2 and done["resubmitted"] == 1
    assert set(queued_shards(redis_db)) == {shard_task_id(j, i) for j in (first, second) for i in range(3)}
    assert redis_db.exists(EPOCH)
    assert admitter.reconcile() == {"rebuilt": 0, "restaged": 0, "resubmitted": 0, "failed": 0}  # seen once


def test_a_restarted_redis_that_lost_its_last_writes_is_rebuilt_too(
    client: TestClient, admitter: Admitter, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Redis restarted and lost its last writes (an AOF's last second) after the last checkpoint: its
    admission count does not show it, but the store holds a recent job Redis knows nothing of, and the pass
    queues it again."""
    first = create(client, admitter)
    admitter.reconcile()  # the store now knows 1 admission, counted in this Redis
    snapshot = {k: redis_db.dump(k) for k in redis_db.keys("*")}
    second = create(client, admitter, dataset={"id": "after-the-checkpoint"})  # no pass before the loss
    redis_db.flushdb()
    for key, value in snapshot.items():
        if value is not None:
            redis_db.restore(key, 0, value)
    assert int(redis_db.get(ADMISSIONS) or 0) == 1 and not redis_db.sismember(ACTIVE, second)
    assert admitter.reconcile()["rebuilt"] == 0  # the same Redis process: it cannot have lost writes
    info = redis_db.info

    def restarted(section: str) -> dict[str, Any]:  # a restart gives Redis a new run id
        return {**info(section), "run_id": "0" * 40}

    monkeypatch.setattr(admitter.redis, "info", restarted)

    done = admitter.reconcile()
    assert done["rebuilt"] == 2 and done["resubmitted"] == 1
    assert set(queued_shards(redis_db)) == {shard_task_id(j, i) for j in (first, second) for i in range(3)}
    assert admitter.reconcile() == {"rebuilt": 0, "restaged": 0, "resubmitted": 0, "failed": 0}  # seen once


def test_a_redis_without_info_is_still_reconciled(
    client: TestClient, admitter: Admitter, s3_store: S3Store, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A server that does not answer INFO (renamed away, say): passes go on, without the restart check."""
    job_id = create(client, admitter)

    def no_info(section: str) -> dict[str, Any]:
        raise ResponseError("unknown command 'INFO'")

    monkeypatch.setattr(admitter.redis, "info", no_info)
    admitter.reconcile()
    assert s3_store.get_json(layout.ADMISSIONS_KEY) == {"count": 1, "redis_run_id": None}
    Job.fetch(finalize_task_id(job_id), connection=admitter.redis).delete()
    assert admitter.reconcile()["resubmitted"] == 1


def test_a_job_whose_finalize_worker_was_lost_is_retried_then_failed(
    client: TestClient, admitter: Admitter, s3_store: S3Store, redis_db: Redis
) -> None:
    job_id = create(client, admitter, num_trajectories=4)
    s3_store.put_json(layout.shard_record_key(job_id, 0), {"target": 4, "attempted": 4, "accepted": 4})
    for attempt in range(admitter.settings.max_recoveries + 1):
        # The worker running finalize was killed on its last try: RQ marks it failed, the record stays queued.
        Job.fetch(finalize_task_id(job_id), connection=redis_db).set_status(JobStatus.FAILED)
        done = admitter.reconcile()
        if attempt < admitter.settings.max_recoveries:
            assert done["resubmitted"] == 1
            assert Job.fetch(finalize_task_id(job_id), connection=redis_db).get_status() == JobStatus.QUEUED
            assert admitter.reconcile()["resubmitted"] == 0  # a finalize that can still run is left alone
    assert done["failed"] == 1
    assert client.get(f"/jobs/{job_id}", headers=auth()).json()["state"] == "failed"  # no stale cached record
    record = s3_store.get_json(layout.job_record_key(job_id))
    assert record["state"] == "failed" and "without finishing the job 3 times" in record["errors"][-1]
    assert not redis_db.sismember(ACTIVE, job_id)


def test_a_pass_over_healthy_queued_jobs_reads_no_records(
    client: TestClient, admitter: Admitter, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Queued jobs whose finalize step can still run are healthy: a pass asks Redis only (it used to read
    every active job's record from the store, and admission waited behind that)."""
    queued = [create(client, admitter, num_trajectories=4, dataset={"id": f"d{i}"}) for i in range(3)]
    ended = create(client, admitter, num_trajectories=4, dataset={"id": "ended"})
    assert client.post(f"/jobs/{ended}/cancel", headers=auth()).json()["state"] == "cancelled"
    # Cancelled before admission: its record is in the store, and Redis knows it ended (no rebuild).
    staged = client.post("/jobs", json=job_body(dataset={"id": "staged"}), headers=auth()).json()["job_id"]
    assert client.post(f"/jobs/{staged}/cancel", headers=auth()).json()["state"] == "cancelled"
    admitter.reconcile()  # the first pass of a fresh Redis rebuilds its index (and sets EPOCH)
    reads: list[str] = []
    writes: list[str] = []
    store = admitter.store
    read, write = store.get_bytes, store.put_bytes
    monkeypatch.setattr(store, "get_bytes", lambda key: reads.append(key) or read(key))
    monkeypatch.setattr(store, "put_bytes", lambda key, *a, **k: writes.append(key) or write(key, *a, **k))
    assert admitter.reconcile() == {"rebuilt": 0, "restaged": 0, "resubmitted": 0, "failed": 0}
    assert reads == [layout.ADMISSIONS_KEY]  # the pass's one read, whatever the number of jobs
    assert writes == []  # and no write: no admission since the last pass
    assert redis_db.smembers(ACTIVE) == {j.encode() for j in queued}  # the cancelled one left, unread
    monkeypatch.undo()
    # A job whose queue entries are gone is still found and queued again.
    Job.fetch(finalize_task_id(queued[0]), connection=redis_db).delete()
    assert admitter.reconcile()["resubmitted"] == 1


def test_admission_goes_on_while_a_reconcile_pass_runs(
    client: TestClient, admitter: Admitter, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A pass can take minutes (after a Redis loss it re-queues every active job from the store): new
    jobs are admitted meanwhile."""
    entered, release = threading.Event(), threading.Event()

    def long_pass() -> dict[str, int]:
        entered.set()
        release.wait(30)
        return {}

    monkeypatch.setattr(admitter, "reconcile", long_pass)
    admitter.start()
    try:
        assert entered.wait(10)
        admitted(client, client.post("/jobs", json=job_body(), headers=auth()).json())
        assert not release.is_set()  # the pass is still running
    finally:
        release.set()
        admitter.stop()


def test_a_reconcile_pass_longer_than_its_lock_keeps_other_passes_out(
    admitter: Admitter, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The reconcile lock is renewed for as long as a pass runs (a pass after a Redis loss can take
    minutes), so a second admitter's pass waits for the next interval instead of doing the same work."""
    monkeypatch.setattr(admission, "RECONCILE_LOCK_S", 0.6)
    passes: list[float] = []
    restage = admitter._restage_abandoned

    def slow_restage() -> int:
        passes.append(time.monotonic())
        if len(passes) == 1:
            time.sleep(1.5)  # 2.5 lock lifetimes
        return restage()

    monkeypatch.setattr(admitter, "_restage_abandoned", slow_restage)
    first = threading.Thread(target=admitter.reconcile)
    first.start()
    while not passes:
        time.sleep(0.01)
    time.sleep(1.0)  # the lock would have lapsed by now without renewal
    assert admitter.reconcile() == {"rebuilt": 0, "restaged": 0, "resubmitted": 0, "failed": 0}
    assert len(passes) == 1  # the second pass did not start
    first.join()
    admitter.reconcile()
    assert len(passes) == 2  # the lock was released with the first pass


def test_burst_watch_defers_up_to_defer_s_from_a_bursts_start_until_the_list_is_empty() -> None:
    watch = BurstWatch(defer_s=1.0)
    assert watch.take_up_to(0.0) == -1  # no look yet: nothing to compare with
    watch.saw(0.0, length=0, took=False)
    assert watch.wait_s(0.005) == pytest.approx(IDLE_POLL_S - 0.005)  # looks a poll interval apart
    assert watch.take_up_to(0.02) == 0  # take only if nothing came since
    watch.saw(0.02, length=3, took=False)  # three came: a burst, from now
    assert watch.burst_since == 0.02 and watch.take_up_to(0.5) == 3
    watch.saw(0.5, length=3, took=True)  # none came since: one taken, and the burst goes on
    assert watch.burst_since == 0.02 and watch.take_up_to(0.52) == 2
    watch.saw(0.52, length=900, took=False)
    assert watch.take_up_to(1.02) == -1  # a second since the burst began: take at every look
    watch.saw(1.02, length=950, took=True)
    watch.saw(1.03, length=949, took=True)
    assert watch.take_up_to(1.04) == -1
    watch.saw(1.04, length=1, took=True)
    watch.saw(1.05, length=0, took=False)  # the list is empty: the burst is over
    assert watch.burst_since is None and watch.take_up_to(1.07) == 0
    assert BurstWatch(defer_s=0.0, last_length=5).take_up_to(0.0) == -1  # 0: never wait


def post(client: TestClient, dataset_id: str) -> str:
    response = client.post("/jobs", json=job_body(dataset={"id": dataset_id}), headers=auth())
    assert response.status_code == 202, response.text
    job_id: str = response.json()["job_id"]
    return job_id


def test_admission_waits_while_posts_keep_arriving_and_admits_once_they_pause(
    client: TestClient, admitter: Admitter, redis_db: Redis
) -> None:
    assert admitter.admit_next(yield_to_bursts=True) is None  # a first look: nothing staged
    first = post(client, "burst-1")
    assert admitter.admit_next(yield_to_bursts=True) is None  # the list grew since the last look
    second = post(client, "burst-2")
    assert admitter.admit_next(yield_to_bursts=True) is None
    assert redis_db.lrange(STAGED, 0, -1) == [second.encode(), first.encode()]
    # No POST since the last look: the burst is over, and the backlog goes in order.
    assert admitter.admit_next(yield_to_bursts=True) == first
    assert admitter.admit_next(yield_to_bursts=True) == second
    assert not redis_db.exists(staged_key(first)) and not redis_db.exists(staged_key(second))
    # A direct call takes what is there at once.
    third = post(client, "burst-3")
    assert admitter.admit_next() == third


def test_a_look_after_an_empty_handed_one_comes_a_poll_interval_later(admitter: Admitter) -> None:
    # Else a call that ended at its deadline, followed by the next at once, would find the list "not grown"
    # over a microsecond and take a job in the middle of a burst.
    start = time.monotonic()
    assert admitter.admit_next(timeout_s=0, yield_to_bursts=True) is None
    assert admitter.admit_next(timeout_s=0, yield_to_bursts=True) is None
    assert time.monotonic() - start >= IDLE_POLL_S


def test_a_burst_longer_than_admission_defer_s_is_admitted_while_it_lasts(
    client: TestClient, admitter: Admitter, redis_db: Redis, settings: Settings
) -> None:
    patient = Admitter(
        redis_db, admitter.store, JobQueue(redis_db, settings), settings.model_copy(update={"admission_defer_s": 0.2})
    )
    assert patient.admit_next(yield_to_bursts=True) is None
    first = post(client, "long-1")
    assert patient.admit_next(yield_to_bursts=True) is None  # the burst starts: deferred
    time.sleep(0.25)
    second = post(client, "long-2")
    assert patient.admit_next(yield_to_bursts=True) == first  # still growing, but deferred long enough
    third = post(client, "long-3")
    assert patient.admit_next(yield_to_bursts=True) == second  # and it keeps admitting while POSTs arrive
    assert patient.admit_next(yield_to_bursts=True) == third
    assert patient.admit_next(yield_to_bursts=True) is None  # the list is empty: that is the burst's end
    fourth = post(client, "long-4")
    assert patient.admit_next(yield_to_bursts=True) is None  # a new burst is deferred again
    assert patient.admit_next(yield_to_bursts=True) == fourth

    eager = Admitter(
        redis_db, admitter.store, JobQueue(redis_db, settings), settings.model_copy(update={"admission_defer_s": 0})
    )
    assert eager.admit_next(yield_to_bursts=True) is None
    fifth = post(client, "long-5")
    assert eager.admit_next(yield_to_bursts=True) == fifth  # 0: admission never waits


def test_a_staged_job_whose_admitter_died_is_taken_up_again(
    client: TestClient, admitter: Admitter, s3_store: S3Store, redis_db: Redis
) -> None:
    response = client.post("/jobs", json=job_body(), headers=auth())
    job_id = response.json()["job_id"]
    # An admitter took it off the list (at Unix time 0: long ago) and died before writing anything.
    assert redis_db.eval(_TAKE, 2, STAGED, ADMITTING, 0.0, -1) == [job_id.encode(), 1]
    assert redis_db.llen(STAGED) == 0 and redis_db.hexists(ADMITTING, job_id)
    assert admitter.reconcile()["restaged"] == 1
    assert admitter.admit_next() == job_id
    assert not redis_db.exists(staged_key(job_id))
    assert s3_store.get_json(layout.job_record_key(job_id))["state"] == "queued"
    assert len(queued_shards(redis_db)) == 2


def test_the_background_admitter_admits_what_post_staged(client: TestClient, redis_db: Redis) -> None:
    job = admitted(client, client.post("/jobs", json=job_body(), headers=auth()).json())
    assert len(queued_shards(redis_db)) == 2 and redis_db.sismember(ACTIVE, job["job_id"])


def test_an_unreadable_staged_record_is_set_aside_not_retried(
    client: TestClient, admitter: Admitter, redis_db: Redis
) -> None:
    # As an API of another code version might stage it: the admitter's JobRecord cannot read it.
    odd = new_resource_id("job")
    redis_db.set(staged_key(odd), json.dumps({"job_id": odd, "tenant": "alpha", "spec": 5}))
    redis_db.sadd(tenant_staged_key("alpha"), odd)
    redis_db.lpush(STAGED, odd)
    response = client.post("/jobs", json=job_body(), headers=auth())
    job_id = response.json()["job_id"]  # staged after it

    assert admitter.admit_next() == odd  # taken, set aside without raising
    assert admitter.admit_next() == job_id
    assert not redis_db.exists(staged_key(odd)) and not redis_db.sismember(tenant_staged_key("alpha"), odd)
    assert b"spec" in redis_db.hget(REJECTED, odd)  # type: ignore[operator]
    assert redis_db.llen(STAGED) == 0 and not redis_db.hexists(ADMITTING, odd)
    assert client.get(f"/jobs/{job_id}", headers=auth()).json()["state"] == "queued"
    assert client.get(f"/jobs/{odd}", headers=auth()).status_code == 404


def test_an_admitter_process_runs_in_the_idle_scheduling_class() -> None:
    # In a child process: the class cannot be raised again without privileges, and pytest must keep its own.
    # Every thread counts: one started before (as imports do) and one after.
    probe = (
        "import os, threading\n"
        "from services.api.admitter import lower_priority\n"
        "before = threading.Event(); threading.Thread(target=before.wait, daemon=True).start()\n"
        "print(lower_priority())\n"
        "after = threading.Event(); threading.Thread(target=after.wait, daemon=True).start()\n"
        "tasks = os.listdir('/proc/self/task')\n"
        "stats = [open(f'/proc/self/task/{t}/stat').read() for t in tasks]\n"
        "print(len(tasks), sorted({s.rsplit(')', 1)[1].split()[38] for s in stats}))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "SCHED_IDLE"
    count, policies = out[1].split(" ", 1)
    assert int(count) >= 3 and policies == f"['{os.SCHED_IDLE}']"  # /proc's policy field, for every thread
