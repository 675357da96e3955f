"""The API against its own OpenAPI document (schemathesis v4): every operation, generated valid and invalid
requests, no server errors, and every response conforms to the documented status codes, content types,
headers and schemas. Real Redis and S3; no worker runs, so created jobs only sit on the queue."""

from collections.abc import Iterator

import pytest
import schemathesis
from dexfactory.settings import Settings
from dexfactory.storage import S3Store
from fastapi import FastAPI
from hypothesis import HealthCheck, settings
from pydantic import SecretStr
from redis import Redis
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.conftest import S3Server
from tests.services.conftest import KEYS, REDIS_URL, auth

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]


@pytest.fixture(scope="module")
def contract_app(s3_server: S3Server) -> Iterator[FastAPI]:
    from services.api.main import create_app

    redis = Redis.from_url(REDIS_URL)
    redis.flushdb()
    store = S3Store(s3_server.settings("contract-tests", prefix="factory"))
    app = create_app(
        Settings(
            store_uri="s3://contract-tests/factory",
            s3_endpoint=s3_server.endpoint,
            s3_access_key=s3_server.admin.access_key,
            s3_secret_key=SecretStr(s3_server.admin.secret_key),
            redis_url=REDIS_URL,
            api_keys={key: tenant for tenant, key in KEYS.items()},
            max_trajectories=1000,
            max_shards_per_job=20,
        ),
        store=store,
    )
    yield app
    redis.flushdb()
    redis.close()


def _document() -> dict[str, object]:
    from services.api.export_openapi import openapi_document

    return openapi_document()  # the app's own (test_openapi checks it is the committed one)


schema = schemathesis.openapi.from_dict(_document())


@schema.parametrize()
@settings(
    max_examples=12,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large],
)
def test_every_operation_keeps_its_contract(case: schemathesis.Case, contract_app: FastAPI) -> None:
    case.call_and_validate(app=contract_app, headers=auth(), checks=CHECKS)
