"""Service tests: a real Redis (DB 13, flushed around each test) and the real S3 server (SeaweedFS)."""

from collections.abc import Iterator
from typing import Any

import pytest
from dexfactory.settings import Settings, get_settings
from dexfactory.storage import S3Store
from fastapi.testclient import TestClient
from pydantic import SecretStr
from redis import Redis

from services.local_stack import settings_env
from tests.conftest import S3Server

REDIS_URL = "redis://127.0.0.1:6379/13"
KEYS = {"alpha": "key-alpha-0123456789", "beta": "key-beta-0123456789"}
MAX_TRAJECTORIES = 1000
MAX_SHARDS = 50


def auth(tenant: str = "alpha") -> dict[str, str]:
    return {"Authorization": f"Bearer {KEYS[tenant]}"}


def job_body(**overrides: Any) -> dict[str, Any]:
    """A small, fast job: 64x64 images, shards of 4."""
    body: dict[str, Any] = {
        "num_trajectories": 8,
        "shard_size": 4,
        "render": {"width": 64, "height": 64},
        "dataset": {"id": "grasps"},
    }
    body.update(overrides)
    return body


@pytest.fixture
def redis_db() -> Iterator[Redis]:
    redis = Redis.from_url(REDIS_URL)
    redis.flushdb()
    yield redis
    redis.flushdb()
    redis.close()


@pytest.fixture
def settings(s3_server: S3Server, s3_store: S3Store, redis_db: Redis) -> Settings:
    return Settings(
        store_uri=f"s3://{s3_store.settings.bucket}/{s3_store.settings.prefix}",
        s3_endpoint=s3_server.endpoint,
        s3_access_key=s3_server.admin.access_key,
        s3_secret_key=SecretStr(s3_server.admin.secret_key),
        redis_url=REDIS_URL,
        api_keys={key: tenant for tenant, key in KEYS.items()},
        max_trajectories=MAX_TRAJECTORIES,
        max_shards_per_job=MAX_SHARDS,
        shard_retries=1,
    )


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    from services.api.main import create_app

    with TestClient(create_app(settings)) as test_client:
        yield test_client


@pytest.fixture
def worker_settings(settings: Settings, monkeypatch: pytest.MonkeyPatch) -> Iterator[Settings]:
    """The settings an in-process worker reads from its environment, as a deployed one would."""
    from services.sim_worker.context import worker_context

    for name, value in settings_env(settings).items():
        monkeypatch.setenv(name, value)
    get_settings.cache_clear()
    worker_context.cache_clear()
    yield settings
    get_settings.cache_clear()
    worker_context.cache_clear()
