"""The bc queue's training task on a real RQ worker (in-process, burst) and a real Redis (DB 9, flushed)."""

from collections.abc import Iterator

import pytest
from dexfactory.bc.record import BCRunRecord, bc_run_key, read_bc_run
from dexfactory.jobs.queue import BC_QUEUE, BC_TASK
from dexfactory.jobs.redis_keys import bc_cancel_key
from dexfactory.settings import Settings, get_settings
from dexfactory.storage import LocalStore
from redis import Redis
from rq import Queue, SimpleWorker

from services.local_stack import settings_env
from services.tasks import TASKS
from tests.bc.conftest import TENANT, run_id, small_spec

REDIS_URL = "redis://127.0.0.1:6379/9"


@pytest.fixture
def redis_db(store: LocalStore, monkeypatch: pytest.MonkeyPatch) -> Iterator[Redis]:
    """Redis DB 9, flushed around the test, and a worker environment naming it and the local store."""
    for name, value in settings_env(Settings(store_uri=str(store.root), redis_url=REDIS_URL)).items():
        monkeypatch.setenv(name, value)
    get_settings.cache_clear()
    redis = Redis.from_url(REDIS_URL)
    redis.flushdb()
    yield redis
    redis.flushdb()
    redis.close()
    get_settings.cache_clear()


def queue_run(store: LocalStore, redis: Redis, n: int) -> str:
    """What ``POST /bc-runs`` does: the queued record, then the task on ``bc``."""
    from datetime import UTC, datetime

    rid = run_id(n)
    record = BCRunRecord(run_id=rid, tenant=TENANT, status="queued", spec=small_spec(), created_at=datetime.now(UTC))
    store.put_json(bc_run_key(rid), record.model_dump(mode="json"))
    Queue(BC_QUEUE, connection=redis).enqueue(TASKS[BC_TASK], rid, job_id=f"{rid}-train")
    return rid


def test_the_worker_trains_a_queued_run_to_succeeded(store: LocalStore, redis_db: Redis) -> None:
    rid = queue_run(store, redis_db, 1)
    SimpleWorker([BC_QUEUE], connection=redis_db).work(burst=True)
    record = read_bc_run(store, rid)
    assert record is not None and record.status == "succeeded", record
    assert record.checkpoint is not None and store.exists(record.checkpoint.key) and record.tenant == TENANT
    job = Queue(BC_QUEUE, connection=redis_db).fetch_job(f"{rid}-train")
    assert job is not None and job.meta["progress"]["epochs_done"] == 1
    result = job.return_value()
    assert result is not None and result["status"] == "succeeded"


def test_a_cancelled_run_ends_cancelled(store: LocalStore, redis_db: Redis) -> None:
    rid = queue_run(store, redis_db, 2)
    redis_db.set(bc_cancel_key(rid), b"1")
    SimpleWorker([BC_QUEUE], connection=redis_db).work(burst=True)
    record = read_bc_run(store, rid)
    assert record is not None and record.status == "cancelled" and record.checkpoint is None
