"""Per-tenant quotas: active jobs, pending trajectories and concurrent trainings are answered with 429 and
``Retry-After``, naming the setting; one tenant's use never counts against another's; a place frees when
the job ends or the training's queue entry is gone. Real Redis and S3; no worker runs."""

import threading
from collections.abc import Iterator
from typing import Any

import pytest
from dexfactory.jobs.queue import train_task_id
from dexfactory.jobs.quota import Quota, QuotaExceededError, check_quotas, tenant_quota
from dexfactory.settings import Settings
from fastapi.testclient import TestClient
from redis import Redis
from rq.job import Job

from tests.services.conftest import auth, job_body


@pytest.fixture
def limited(settings: Settings) -> Iterator[TestClient]:
    from services.api.main import create_app

    limits = {"max_active_jobs_per_tenant": 2, "max_pending_trajectories_per_tenant": 20, "max_trainings_per_tenant": 2}
    with TestClient(create_app(settings.model_copy(update=limits))) as client:
        yield client


def _busy(response: Any, setting: str) -> str:
    assert response.status_code == 429, response.text
    assert int(response.headers["Retry-After"]) > 0
    detail: str = response.json()["detail"]
    assert setting in detail
    return detail


def _job(client: TestClient, n: int, dataset: str, tenant: str = "alpha") -> Any:
    return client.post("/jobs", json=job_body(num_trajectories=n, dataset={"id": dataset}), headers=auth(tenant))


def test_active_jobs_are_bounded_per_tenant_and_free_again_when_one_ends(limited: TestClient) -> None:
    first, second = (_job(limited, 2, f"d{i}") for i in range(2))
    assert first.status_code == second.status_code == 202
    detail = _busy(_job(limited, 2, "d2"), "max_active_jobs_per_tenant")
    assert "2 of your jobs are queued or running (limit 2" in detail
    assert _job(limited, 2, "d2", tenant="beta").status_code == 202  # another tenant's count is its own
    assert limited.post(f"/jobs/{first.json()['job_id']}/cancel", headers=auth()).status_code == 200
    assert _job(limited, 2, "d2").status_code == 202


def test_pending_trajectories_are_bounded_per_tenant(limited: TestClient) -> None:
    assert _job(limited, 16, "big").status_code == 202
    detail = _busy(_job(limited, 8, "more"), "max_pending_trajectories_per_tenant")
    assert "16 of your trajectories are still pending and this request adds 8 (limit 20" in detail
    assert _job(limited, 4, "fits").status_code == 202
    assert _job(limited, 16, "big", tenant="beta").status_code == 202


def _train(client: TestClient, tenant: str = "alpha") -> Any:
    return client.post("/policies", json={"total_timesteps": 1000}, headers=auth(tenant))


def test_concurrent_trainings_are_bounded_per_tenant(limited: TestClient, redis_db: Redis) -> None:
    ids = [_train(limited).json()["policy_id"] for _ in range(2)]
    detail = _busy(_train(limited), "max_trainings_per_tenant")
    assert "2 of your trainings are queued or running (limit 2" in detail
    assert _train(limited, "beta").status_code == 202
    Job.fetch(train_task_id(ids[0]), connection=redis_db).delete()  # its queue entry is gone: no place held
    assert _train(limited).status_code == 202


def _at_once(post: Any, n: int = 5) -> list[int]:
    """The status codes of ``n`` requests sent at the same time, sorted."""
    codes: list[int] = []
    threads = [threading.Thread(target=lambda i=i: codes.append(post(i).status_code)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sorted(codes)


def test_concurrent_training_posts_never_pass_the_limit(limited: TestClient) -> None:
    assert _at_once(lambda _: _train(limited)) == [202, 202, 429, 429, 429]


def test_concurrent_job_posts_never_pass_the_limit(limited: TestClient) -> None:
    assert _at_once(lambda i: _job(limited, 2, f"race{i}")) == [202, 202, 429, 429, 429]


def test_one_helper_names_the_first_quota_passed(redis_db: Redis) -> None:
    quotas = [Quota("things are held", "max_things", 3, lambda: 1), Quota("bytes are held", "max_bytes", 10, lambda: 9)]
    check_quotas(quotas[:1], 7)
    with pytest.raises(QuotaExceededError) as busy:
        check_quotas([quotas[0], Quota("bytes are held", "max_bytes", 10, lambda: 9, adding=2)], 7)
    assert str(busy.value).startswith("9 of your bytes are held and this request adds 2 (limit 10, max_bytes)")
    assert busy.value.retry_after_s == 7
    ran = []
    with tenant_quota(redis_db, "things", "alpha", quotas, 7):
        ran.append(True)
    assert ran == [True]
