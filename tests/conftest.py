"""Test setup: offline Menagerie models, headless rendering, and a real S3 server (SeaweedFS, one a session)."""

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

_MENAGERIE = Path(__file__).resolve().parents[2] / "shared" / "menagerie"
if "MENAGERIE_ROOT" not in os.environ and _MENAGERIE.is_dir():
    os.environ["MENAGERIE_ROOT"] = str(_MENAGERIE)
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from dexfactory.storage import S3Settings, S3Store  # noqa: E402 - after the env

from services.local_stack import free_port, wait_until_listening  # noqa: E402
from services.seaweedfs import Identity, SeaweedFS, presign_identity, services_identity  # noqa: E402

__all__ = ["free_port", "wait_until_listening"]

#: The store the factory's own identities are scoped to on the session's server (tests/datasets/test_presign_access.py).
FACTORY_BUCKET, FACTORY_PREFIX = "factory-data", "factory"
#: Seconds the session's server may take to stop before SIGKILL: its data are thrown away, so the 15 s its
#: filer waits for its own subscriptions on SIGTERM (services.seaweedfs) would only make the suite slower.
STOP_S = 2.0


@dataclass(frozen=True)
class S3Server:
    """The session's S3 server and its identities (each with fresh random credentials):

    - ``admin``: every bucket (tests make a bucket each, and only an Admin may);
    - ``reader``: reads every bucket and does nothing else (a presign key for the tests' own buckets);
    - ``services`` and ``presign``: what ``make up`` gives the services and the presigner, scoped to the store
      ``s3://FACTORY_BUCKET/FACTORY_PREFIX``."""

    server: SeaweedFS
    admin: Identity
    reader: Identity
    services: Identity
    presign: Identity

    @property
    def endpoint(self) -> str:
        return self.server.endpoint

    def settings(self, bucket: str, identity: Identity | None = None, **kwargs: Any) -> S3Settings:
        """``S3Settings`` for ``bucket`` on this server, signed by ``identity`` (``admin`` when None)."""
        who = identity or self.admin
        return S3Settings(
            endpoint=self.endpoint, bucket=bucket, access_key=who.access_key, secret_key=who.secret_key, **kwargs
        )

    def env(self) -> dict[str, str]:
        """The ``DEXFACTORY_S3_*`` variables that reach this server as ``admin`` (``open_store`` of an s3:// URI)."""
        return {
            "DEXFACTORY_S3_ENDPOINT": self.endpoint,
            "DEXFACTORY_S3_ACCESS_KEY": self.admin.access_key,
            "DEXFACTORY_S3_SECRET_KEY": self.admin.secret_key,
        }


@pytest.fixture(scope="session")
def s3_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[S3Server]:
    admin, reader = Identity.generate("tests", "Admin"), Identity.generate("tests-reader", "Read")
    services, presign = services_identity(FACTORY_BUCKET), presign_identity(FACTORY_BUCKET, FACTORY_PREFIX)
    # Small volumes, and room for a volume for each test's bucket.
    server = SeaweedFS(tmp_path_factory.mktemp("seaweedfs"), [admin, reader, services, presign], volume_size_mb=64,
                       max_volumes=2000)  # fmt: skip
    with server.running(stop_s=STOP_S):
        yield S3Server(server, admin, reader, services, presign)


@pytest.fixture(scope="session")
def s3_endpoint(s3_server: S3Server) -> str:
    """The test session's S3 endpoint: 'host:port'."""
    return s3_server.endpoint


@pytest.fixture
def s3_store(s3_server: S3Server, request: pytest.FixtureRequest) -> S3Store:
    """An S3Store on its own bucket (one per test, so tests never see each other's objects)."""
    bucket = "t-" + request.node.name.lower().replace("_", "-").replace("[", "-").replace("]", "")[:50].strip("-")
    store = S3Store(s3_server.settings(bucket, prefix="factory"))
    s3_server.server.grow(bucket)
    return store
