"""The key presigned URLs are signed with can read the factory's objects and nothing else.

``read_only_policy`` is judged by an IAM policy evaluator: a moto_server of its own with IAM authorization
switched on (every request signed by a known key and allowed by that key's policies), reached through
``S3Store`` as the API's presigner reaches the store. moto checks header-signed requests, not presigned
URLs' query signatures, so what is tested is what the signing key may do: a URL can do no more.
"""

import json
from collections.abc import Iterator
from typing import Any

import boto3
import httpx
import pytest
from dexfactory.settings import Settings
from dexfactory.storage.base import StorageError
from dexfactory.storage.presign_access import read_only_policy
from dexfactory.storage.s3 import S3Settings, S3Store
from pydantic import SecretStr, ValidationError

from tests.conftest import moto_server

BUCKET, PREFIX = "factory-data", "factory"
ALLOW_ALL = {"Version": "2012-10-17", "Statement": [{"Effect": "Allow", "Action": "*", "Resource": "*"}]}


@pytest.fixture
def iam_endpoint() -> Iterator[str]:
    """A moto_server of this test's own: it switches IAM authorization on, which the session's must not."""
    with moto_server() as endpoint:
        yield endpoint


def _iam(endpoint: str, key: dict[str, str] | None = None) -> Any:
    creds = key or {"AccessKeyId": "bootstrap", "SecretAccessKey": "bootstrap"}
    return boto3.client(
        "iam", endpoint_url=f"http://{endpoint}", region_name="us-east-1",
        aws_access_key_id=creds["AccessKeyId"], aws_secret_access_key=creds["SecretAccessKey"],
    )  # fmt: skip


def _user(iam: Any, name: str, policy: dict[str, Any]) -> dict[str, str]:
    iam.create_user(UserName=name)
    iam.put_user_policy(UserName=name, PolicyName=f"{name}-policy", PolicyDocument=json.dumps(policy))
    key: dict[str, str] = iam.create_access_key(UserName=name)["AccessKey"]
    return key


def _store(endpoint: str, key: dict[str, str], prefix: str = PREFIX, **kw: Any) -> S3Store:
    settings = S3Settings(
        endpoint=endpoint, bucket=BUCKET, prefix=prefix, access_key=key["AccessKeyId"],
        secret_key=key["SecretAccessKey"],
    )  # fmt: skip
    return S3Store(settings, **kw)


def test_the_presign_key_reads_the_factorys_objects_and_nothing_else(iam_endpoint: str) -> None:
    # IAM authorization from the fourth request on: the first three make an administrator.
    httpx.post(f"http://{iam_endpoint}/moto-api/reset-auth", content=b"3").raise_for_status()
    admin = _user(_iam(iam_endpoint), "admin", ALLOW_ALL)
    reader = _user(_iam(iam_endpoint, admin), "presign", read_only_policy(BUCKET, PREFIX))

    factory = _store(iam_endpoint, admin)  # the services' key: creates the bucket
    factory.put_bytes("datasets/ds-1/data/chunk-000/file-000.parquet", b"rows")
    _store(iam_endpoint, admin, prefix="other-team").put_bytes("notes.txt", b"private")

    signer = _store(iam_endpoint, reader, create_bucket=False)
    assert signer.get_bytes("datasets/ds-1/data/chunk-000/file-000.parquet") == b"rows"
    assert signer.presign_get("datasets/ds-1/data/chunk-000/file-000.parquet")  # checks the object: a HEAD
    for refused in (
        lambda: signer.put_bytes("datasets/ds-1/extra.bin", b"x"),
        lambda: signer.delete("datasets/ds-1/data/chunk-000/file-000.parquet"),
        lambda: list(signer.list("datasets/")),
        lambda: _store(iam_endpoint, reader, prefix="other-team", create_bucket=False).get_bytes("notes.txt"),
    ):
        with pytest.raises(StorageError, match="AccessDenied"):
            refused()
    assert factory.get_bytes("datasets/ds-1/data/chunk-000/file-000.parquet") == b"rows"  # nothing was changed
    # The evaluator is on: a key the server never issued is refused outright.
    stranger = {"AccessKeyId": "AKIANOTISSUED0000000", "SecretAccessKey": "x"}
    with pytest.raises(StorageError, match="InvalidAccessKeyId"):
        _store(iam_endpoint, stranger, create_bucket=False).get_bytes("datasets/ds-1/data/chunk-000/file-000.parquet")


def test_the_policy_names_the_stores_prefix_only() -> None:
    (statement,) = read_only_policy("b", "/factory/")["Statement"]
    assert statement == {"Effect": "Allow", "Action": ["s3:GetObject"], "Resource": ["arn:aws:s3:::b/factory/*"]}
    assert read_only_policy("b")["Statement"][0]["Resource"] == ["arn:aws:s3:::b/*"]


def test_the_presign_key_comes_as_a_pair_and_signs_only_s3_stores() -> None:
    with pytest.raises(ValidationError, match="PRESIGN_SECRET_KEY"):
        Settings(s3_presign_access_key="reader")
    pair = {"s3_presign_access_key": "reader", "s3_presign_secret_key": SecretStr("reader-secret")}
    assert Settings(store_uri="/tmp/store", **pair).presign_s3_settings() is None  # type: ignore[arg-type]
    s3 = Settings(store_uri="s3://grasps/factory", s3_endpoint="s3:9000", **pair)  # type: ignore[arg-type]
    scoped = s3.presign_s3_settings()
    assert scoped is not None
    assert (scoped.access_key, scoped.secret_key, scoped.bucket, scoped.prefix, scoped.endpoint) == (
        "reader", "reader-secret", "grasps", "factory", "s3:9000",
    )  # fmt: skip


def test_store_init_makes_the_bucket_and_says_which_key_signs(
    s3_endpoint: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dexfactory.cli import app
    from dexfactory.settings import get_settings
    from typer.testing import CliRunner

    for name, value in {
        "STORE_URI": "s3://t-store-init/factory", "S3_ENDPOINT": s3_endpoint,
        "S3_PRESIGN_ACCESS_KEY": "dxfr-reader", "S3_PRESIGN_SECRET_KEY": "reader-secret",
    }.items():  # fmt: skip
        monkeypatch.setenv(f"DEXFACTORY_{name}", value)
    get_settings.cache_clear()
    try:
        skipped = CliRunner().invoke(app, ["store-init", "--no-presign-user"])
        assert skipped.exit_code == 0, skipped.output
        assert "store s3://t-store-init/factory" in skipped.output and "signed with dxfr-reader" in skipped.output
        S3Store(S3Settings(endpoint=s3_endpoint, bucket="t-store-init"), create_bucket=False).put_bytes("k", b"v")
        # moto_server has no MinIO admin API: the refusal is one clear line, and a failing exit.
        refused = CliRunner().invoke(app, ["store-init"])
        assert refused.exit_code == 1
        assert "refused to set up the presign key dxfr-reader" in refused.output
        assert "--no-presign-user" in refused.output
    finally:
        get_settings.cache_clear()
