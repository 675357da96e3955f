"""Fair scheduling on ``sim``: tenant A's big job holds at most ``tenant_shard_concurrency`` places on the
queue (RQ's rate limit, keyed by tenant), so tenant B's small job, submitted after it, finishes while A's is
still far from done. A real Redis and a real RQ worker (``SimpleWorker``, in this process); the shard and
finalize tasks are stand-ins that only record the order they ran in, so no simulation runs."""

from collections.abc import Iterator

import pytest
from dexfactory.datasets.spec import DatasetTarget, GenerationSpec
from dexfactory.jobs.queue import FINALIZE_TASK, SHARD_TASK, JobQueue, shard_task_id
from dexfactory.jobs.record import JobRecord, now
from dexfactory.settings import Settings
from redis import Redis
from rq import SimpleWorker
from rq.job import Job, JobStatus

from services.tasks import TASKS

REDIS_URL = "redis://127.0.0.1:6379/6"
RAN = "test:fair:ran"


def fake_shard(job_id: str, shard_index: int) -> None:
    Redis.from_url(REDIS_URL).rpush(RAN, f"{job_id} shard {shard_index}")


def fake_finalize(job_id: str) -> None:
    Redis.from_url(REDIS_URL).rpush(RAN, f"{job_id} finalize")


#: The real task table with shards and finalize steps that only say they ran.
FAKE_TASKS = {**TASKS, SHARD_TASK: f"{__name__}.fake_shard", FINALIZE_TASK: f"{__name__}.fake_finalize"}


@pytest.fixture
def redis() -> Iterator[Redis]:
    connection = Redis.from_url(REDIS_URL)
    connection.flushdb()
    yield connection
    connection.flushdb()
    connection.close()


def _record(job_id: str, tenant: str, trajectories: int, shard_size: int) -> JobRecord:
    spec = GenerationSpec(
        num_trajectories=trajectories, shard_size=shard_size, dataset=DatasetTarget(id=job_id), policy="reference"
    )
    t = now()
    return JobRecord(job_id=job_id, tenant=tenant, spec=spec, request_hash="0" * 64, created_at=t, updated_at=t)


def test_a_small_job_of_tenant_b_finishes_while_tenant_a_s_big_job_is_far_from_done(redis: Redis) -> None:
    settings = Settings(redis_url=REDIS_URL, tenant_shard_concurrency=4, shard_retries=0)
    queue = JobQueue(redis, settings, FAKE_TASKS)
    big = _record("job-a", "alpha", trajectories=100_000, shard_size=1000)  # 100 shards
    small = _record("job-b", "beta", trajectories=10, shard_size=5)  # 2 shards
    queue.submit(big)
    queue.submit(small)

    # A's shards past its 4 places wait in RQ's rate-limited set, not on the queue.
    statuses = [j.get_status() for j in Job.fetch_many([shard_task_id("job-a", i) for i in range(100)], redis)]
    assert statuses.count(JobStatus.QUEUED) == 4
    assert statuses.count(JobStatus.RATE_LIMITED) == 96
    assert queue.sim.count == 4 + 2  # A's four, then B's two

    SimpleWorker([queue.sim], connection=redis).work(burst=True)
    ran = [entry.decode() for entry in redis.lrange(RAN, 0, -1)]
    assert len(ran) == 100 + 1 + 2 + 1  # every shard and both finalize steps ran, each once
    b_done = ran.index("job-b finalize")
    a_before_b = sum(entry.startswith("job-a shard") for entry in ran[:b_done])
    assert a_before_b <= 4 + 1  # B waited for the stretch A held when B came, not for A's 100 shards
    assert ran.index("job-a finalize") == len(ran) - 1
    # A's shards still ran in order, and all of them.
    a_order = [int(entry.rsplit(" ", 1)[1]) for entry in ran if entry.startswith("job-a shard")]
    assert a_order == list(range(100))


def test_without_a_limit_b_would_wait_for_all_of_a(redis: Redis) -> None:
    """The control: with places for all of A's shards, B's job ends after every one of them."""
    settings = Settings(redis_url=REDIS_URL, tenant_shard_concurrency=1000, shard_retries=0)
    queue = JobQueue(redis, settings, FAKE_TASKS)
    queue.submit(_record("job-a", "alpha", trajectories=20_000, shard_size=1000))
    queue.submit(_record("job-b", "beta", trajectories=10, shard_size=5))
    SimpleWorker([queue.sim], connection=redis).work(burst=True)
    ran = [entry.decode() for entry in redis.lrange(RAN, 0, -1)]
    assert sum(entry.startswith("job-a shard") for entry in ran[: ran.index("job-b finalize")]) == 20


def test_cancel_takes_rate_limited_shards_off_too(redis: Redis) -> None:
    settings = Settings(redis_url=REDIS_URL, tenant_shard_concurrency=2, shard_retries=0)
    queue = JobQueue(redis, settings, FAKE_TASKS)
    record = _record("job-a", "alpha", trajectories=10_000, shard_size=1000)  # 10 shards, 8 wait
    queue.submit(record)
    assert queue.active_jobs("alpha") == 1
    assert queue.pending_trajectories("alpha") == 10_000
    queue.cancel(record)
    statuses = {j.get_status() for j in Job.fetch_many([shard_task_id("job-a", i) for i in range(10)], redis)}
    assert statuses == {JobStatus.CANCELED}
    SimpleWorker([queue.sim], connection=redis).work(burst=True)
    assert not [e for e in redis.lrange(RAN, 0, -1) if b"shard" in e]
    queue.forget(record)
    assert queue.active_jobs("alpha") == 0
    assert queue.pending_trajectories("alpha") == 0


def flaky_shard(job_id: str, shard_index: int) -> None:
    """Fails the first try of every shard, then records it."""
    redis = Redis.from_url(REDIS_URL)
    if redis.incr(f"test:fair:tries:{job_id}:{shard_index}") == 1:
        raise RuntimeError("first try fails")
    redis.rpush(RAN, f"{job_id} shard {shard_index}")


def test_a_retried_shard_keeps_its_tenant_s_places_flowing(redis: Redis) -> None:
    """A failed try frees its place and goes back to the waiting set: with one place, every shard still runs."""
    tasks = {**FAKE_TASKS, SHARD_TASK: f"{__name__}.flaky_shard"}
    queue = JobQueue(redis, Settings(redis_url=REDIS_URL, tenant_shard_concurrency=1, shard_retries=1), tasks)
    queue.submit(_record("job-a", "alpha", trajectories=5_000, shard_size=1000))  # 5 shards
    SimpleWorker([queue.sim], connection=redis).work(burst=True)
    ran = [entry.decode() for entry in redis.lrange(RAN, 0, -1)]
    assert sorted(ran[:-1]) == sorted(f"job-a shard {i}" for i in range(5)) and ran[-1] == "job-a finalize"
