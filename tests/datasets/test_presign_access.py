"""The key presigned URLs are signed with may read the datasets' files and nothing else; the URLs work for
their object only, and not once tampered with or expired.

Against SeaweedFS, the session's S3 server (``tests.conftest``), with the identities ``make up`` and
``deploy/gen-env.sh`` give the factory (``services.seaweedfs``): the services' identity (its bucket only) and
the presign identity (GET and HEAD under the datasets' prefix only), reached through ``S3Store`` as the
services and the API's presigner reach the store. moto checked none of this: it accepts any signature, never
expires a URL and enforces no permission.

moto stays for one test: ``read_only_policy``, the IAM policy MinIO and AWS users give the presign key, judged
by moto's IAM policy evaluator. SeaweedFS says the same with an identity's actions, not with IAM policy
documents, so it cannot judge that document.
"""

import json
import subprocess
import time
from collections.abc import Callable, Iterator
from datetime import timedelta
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

import boto3
import httpx
import pytest
from dexfactory.datasets import layout
from dexfactory.settings import Settings
from dexfactory.storage.base import StorageError
from dexfactory.storage.presign_access import PRESIGNED_PREFIX, presign_scope, read_only_policy
from dexfactory.storage.s3 import S3Settings, S3Store
from pydantic import SecretStr, ValidationError

from services import seaweedfs
from services.local_stack import free_port, moto_command, wait_until_listening
from tests.conftest import FACTORY_BUCKET, FACTORY_PREFIX, S3Server

DATASET = "datasets/alpha/ds-1/"
FILE, SIBLING = DATASET + "data/chunk-000/file-000.parquet", DATASET + "meta/info.json"
JOB_RECORD = "jobs/job-1/job.json"  # the factory's, outside the datasets' prefix
REFUSED = 403


@pytest.fixture(scope="module")
def factory(s3_server: S3Server) -> S3Store:
    """The factory's store as the services reach it (their identity creates the bucket), with a dataset's
    two files and a job record."""
    store = S3Store(s3_server.settings(FACTORY_BUCKET, s3_server.services, prefix=FACTORY_PREFIX))
    for key, data in ((FILE, b"rows"), (SIBLING, b"{}"), (JOB_RECORD, b"{}")):
        store.put_bytes(key, data)
    return store


@pytest.fixture(scope="module")
def presigner(s3_server: S3Server, factory: S3Store) -> S3Store:
    """The factory's store as the API's presigner reaches it: the presign identity."""
    return S3Store(s3_server.settings(FACTORY_BUCKET, s3_server.presign, prefix=FACTORY_PREFIX), create_bucket=False)


def _with_query(url: str, **changes: str) -> str:
    parts = urlsplit(url)
    query = dict(parse_qsl(parts.query))
    return urlunsplit(parts._replace(query=urlencode({**query, **changes})))


def test_a_presigned_url_reads_its_object_and_no_other(factory: S3Store, presigner: S3Store) -> None:
    url = presigner.presign_get(FILE)  # checks the object first: a HEAD, which Read allows
    assert httpx.get(url).content == b"rows"
    assert httpx.get(url.replace("data/chunk-000/file-000.parquet", "meta/info.json")).status_code == REFUSED
    assert httpx.head(url).status_code == REFUSED  # the method is signed too
    assert httpx.put(url, content=b"x").status_code == REFUSED
    assert httpx.delete(url).status_code == REFUSED
    assert factory.get_bytes(FILE) == b"rows"


def _other_signature(url: str) -> str:
    signature = dict(parse_qsl(urlsplit(url).query))["X-Amz-Signature"]
    return _with_query(url, **{"X-Amz-Signature": ("0" if signature[0] != "0" else "1") + signature[1:]})


@pytest.mark.parametrize(
    "tamper",
    [
        _other_signature,
        lambda url: _with_query(url, **{"X-Amz-Expires": "43200"}),  # a longer life
        lambda url: _with_query(url, **{"X-Amz-Date": "20300101T000000Z"}),  # a later start
        lambda url: url.replace(FACTORY_PREFIX + "/" + FILE, FACTORY_PREFIX + "/" + JOB_RECORD),  # another object
    ],
    ids=["signature", "expires", "date", "object"],
)
def test_a_tampered_url_is_refused(presigner: S3Store, tamper: Callable[[str], str]) -> None:
    url = presigner.presign_get(FILE)
    assert httpx.get(url).status_code == 200
    tampered = tamper(url)
    assert tampered != url and httpx.get(tampered).status_code == REFUSED


def test_an_expired_url_is_refused(presigner: S3Store) -> None:
    url = presigner.presign_get(FILE, timedelta(seconds=2))  # X-Amz-Date is in whole seconds: 1 to 2 s left
    assert httpx.get(url).status_code == 200
    time.sleep(3)
    expired = httpx.get(url)
    assert expired.status_code == REFUSED and "expired" in expired.text


def test_the_presign_identity_reads_the_datasets_files_and_nothing_else(
    s3_server: S3Server, factory: S3Store, presigner: S3Store
) -> None:
    assert presigner.get_bytes(FILE) == b"rows" and presigner.size(SIBLING) == 2
    elsewhere = S3Store(s3_server.settings("t-presign-elsewhere", prefix=FACTORY_PREFIX))  # the tests' admin
    elsewhere.put_bytes(FILE, b"another bucket's")

    def as_presign(bucket: str, **kw: Any) -> S3Store:
        return S3Store(s3_server.settings(bucket, s3_server.presign, prefix=FACTORY_PREFIX), **kw)

    for refused in (
        lambda: presigner.put_bytes(DATASET + "extra.bin", b"x"),
        lambda: presigner.put_bytes(FILE, b"overwritten"),
        lambda: presigner.delete(FILE),
        lambda: presigner.copy(FILE, DATASET + "copy.bin"),
        lambda: list(presigner.list("datasets/")),
        lambda: presigner.get_bytes(JOB_RECORD),  # the factory's bucket, outside the datasets
        lambda: as_presign(elsewhere.settings.bucket, create_bucket=False).get_bytes(FILE),
        lambda: as_presign("t-presign-made"),  # makes its bucket
    ):
        with pytest.raises(StorageError, match="AccessDenied"):
            refused()
    # A URL it signs for what it may not read is refused by the server, whoever handed it out.
    assert httpx.get(presigner.presign_get(JOB_RECORD, check_exists=False)).status_code == REFUSED
    assert factory.get_bytes(FILE) == b"rows" and sorted(factory.list("")) == sorted([FILE, SIBLING, JOB_RECORD])


def test_the_services_identity_has_its_bucket_and_no_other(s3_server: S3Server, factory: S3Store) -> None:
    factory.copy(FILE, "scratch/copy.bin")
    assert factory.get_bytes("scratch/copy.bin") == b"rows"
    factory.delete("scratch/copy.bin")
    elsewhere = S3Store(s3_server.settings("t-services-elsewhere"))
    elsewhere.put_bytes("k", b"v")
    as_services = s3_server.services
    with pytest.raises(StorageError, match="AccessDenied"):
        S3Store(s3_server.settings(elsewhere.settings.bucket, as_services), create_bucket=False).get_bytes("k")
    with pytest.raises(StorageError, match="AccessDenied"):
        S3Store(s3_server.settings("t-services-made", as_services))


def test_a_wrong_secret_or_an_unknown_key_is_refused(s3_server: S3Server, factory: S3Store) -> None:
    wrong = s3_server.settings(FACTORY_BUCKET, s3_server.presign, prefix=FACTORY_PREFIX).model_copy(
        update={"secret_key": s3_server.services.secret_key}
    )
    with pytest.raises(StorageError, match="SignatureDoesNotMatch"):
        S3Store(wrong, create_bucket=False).get_bytes(FILE)
    assert httpx.get(S3Store(wrong, create_bucket=False).presign_get(FILE, check_exists=False)).status_code == 403
    stranger = wrong.model_copy(update={"access_key": "dxfNOTISSUED00000000"})
    with pytest.raises(StorageError, match="InvalidAccessKeyId"):
        S3Store(stranger, create_bucket=False).get_bytes(FILE)
    anonymous = f"http://{s3_server.endpoint}/{FACTORY_BUCKET}/{FACTORY_PREFIX}/{FILE}"
    assert httpx.get(anonymous).status_code == REFUSED


def test_the_factorys_identities_are_scoped_as_documented() -> None:
    assert seaweedfs.services_identity("grasps").actions == ("Admin:grasps",)
    assert seaweedfs.presign_identity("grasps", "/factory/").actions == ("Read:grasps/factory/datasets/*",)
    assert seaweedfs.presign_identity("grasps").actions == ("Read:grasps/datasets/*",)
    assert presign_scope("grasps", "factory") == "grasps/factory/datasets/"
    # What the API presigns is what the scope covers: the datasets' files.
    assert layout.dataset_prefix(layout.tenant_dataset_id("alpha", "ds")).startswith(PRESIGNED_PREFIX)
    a, b = seaweedfs.presign_identity("grasps"), seaweedfs.presign_identity("grasps")
    assert a.access_key != b.access_key and a.secret_key != b.secret_key  # fresh each time, never a default
    assert a.secret_key not in repr(a)


def test_the_weed_binary_is_the_pinned_release() -> None:
    assert seaweedfs.version() == seaweedfs.VERSION


# --- moto, for the IAM policy MinIO and AWS users give the presign key ---------------------------------------

BUCKET, PREFIX = "factory-data", "factory"
ALLOW_ALL = {"Version": "2012-10-17", "Statement": [{"Effect": "Allow", "Action": "*", "Resource": "*"}]}


@pytest.fixture
def iam_endpoint() -> Iterator[str]:
    """A moto_server of this test's own, with IAM authorization switched on (the only use of moto left in the
    suite: an IAM policy evaluator, which SeaweedFS is not)."""
    port = free_port()
    proc = subprocess.Popen(moto_command(port), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_until_listening(port)
        yield f"127.0.0.1:{port}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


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


def test_the_iam_policy_reads_the_datasets_files_and_nothing_else(iam_endpoint: str) -> None:
    # IAM authorization from the fourth request on: the first three make an administrator.
    httpx.post(f"http://{iam_endpoint}/moto-api/reset-auth", content=b"3").raise_for_status()
    admin = _user(_iam(iam_endpoint), "admin", ALLOW_ALL)
    reader = _user(_iam(iam_endpoint, admin), "presign", read_only_policy(BUCKET, PREFIX))

    factory = _store(iam_endpoint, admin)  # the services' key: creates the bucket
    factory.put_bytes(FILE, b"rows")
    factory.put_bytes(JOB_RECORD, b"{}")
    _store(iam_endpoint, admin, prefix="other-team").put_bytes(FILE, b"private")

    signer = _store(iam_endpoint, reader, create_bucket=False)
    assert signer.get_bytes(FILE) == b"rows"
    assert signer.presign_get(FILE)  # checks the object: a HEAD
    for refused in (
        lambda: signer.put_bytes(DATASET + "extra.bin", b"x"),
        lambda: signer.delete(FILE),
        lambda: list(signer.list("datasets/")),
        lambda: signer.get_bytes(JOB_RECORD),
        lambda: _store(iam_endpoint, reader, prefix="other-team", create_bucket=False).get_bytes(FILE),
    ):
        with pytest.raises(StorageError, match="AccessDenied"):
            refused()
    assert factory.get_bytes(FILE) == b"rows"  # nothing was changed
    # The evaluator is on: a key the server never issued is refused outright.
    stranger = {"AccessKeyId": "AKIANOTISSUED0000000", "SecretAccessKey": "x"}
    with pytest.raises(StorageError, match="InvalidAccessKeyId"):
        _store(iam_endpoint, stranger, create_bucket=False).get_bytes(FILE)


def test_the_policy_names_the_stores_datasets_only() -> None:
    (statement,) = read_only_policy("b", "/factory/")["Statement"]
    assert statement == {
        "Effect": "Allow", "Action": ["s3:GetObject"], "Resource": ["arn:aws:s3:::b/factory/datasets/*"],
    }  # fmt: skip
    assert read_only_policy("b")["Statement"][0]["Resource"] == ["arn:aws:s3:::b/datasets/*"]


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
    s3_server: S3Server, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dexfactory.cli import app
    from dexfactory.settings import get_settings
    from typer.testing import CliRunner

    for name, value in {
        "STORE_URI": "s3://t-store-init/factory", "S3_ENDPOINT": s3_server.endpoint,
        "S3_ACCESS_KEY": s3_server.admin.access_key, "S3_SECRET_KEY": s3_server.admin.secret_key,
        "S3_PRESIGN_ACCESS_KEY": "dxfr-reader", "S3_PRESIGN_SECRET_KEY": "reader-secret",
    }.items():  # fmt: skip
        monkeypatch.setenv(f"DEXFACTORY_{name}", value)
    get_settings.cache_clear()
    try:
        skipped = CliRunner().invoke(app, ["store-init", "--no-presign-user"])
        assert skipped.exit_code == 0, skipped.output
        assert "store s3://t-store-init/factory" in skipped.output and "signed with dxfr-reader" in skipped.output
        S3Store(s3_server.settings("t-store-init"), create_bucket=False).put_bytes("k", b"v")
        # SeaweedFS has no MinIO admin API: the refusal is one clear line, and a failing exit.
        refused = CliRunner().invoke(app, ["store-init"])
        assert refused.exit_code == 1
        assert "refused to set up the presign key dxfr-reader" in refused.output
        assert "--no-presign-user" in refused.output
    finally:
        get_settings.cache_clear()
