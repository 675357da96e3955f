"""Test setup: offline Menagerie models, headless rendering, and a real S3 endpoint (moto_server)."""

import os
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

_MENAGERIE = Path(__file__).resolve().parents[2] / "shared" / "menagerie"
if "MENAGERIE_ROOT" not in os.environ and _MENAGERIE.is_dir():
    os.environ["MENAGERIE_ROOT"] = str(_MENAGERIE)
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from services.local_stack import free_port, moto_command, wait_until_listening  # noqa: E402 - after the env

__all__ = ["free_port", "wait_until_listening"]


@contextmanager
def moto_server() -> Iterator[str]:
    """A real S3-compatible server (moto_server, in memory) on loopback while the block runs: 'host:port'."""
    port = free_port()
    proc = subprocess.Popen(moto_command(port), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_until_listening(port)
        yield f"127.0.0.1:{port}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.fixture(scope="session")
def s3_endpoint() -> Iterator[str]:
    """The test session's S3 endpoint: 'host:port'."""
    with moto_server() as endpoint:
        yield endpoint


@pytest.fixture
def s3_store(s3_endpoint: str, request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    """An S3Store on its own bucket (one per test, so tests never see each other's objects)."""
    from dexfactory.storage import S3Settings, S3Store

    bucket = "t-" + request.node.name.lower().replace("_", "-").replace("[", "-").replace("]", "")[:50].strip("-")
    return S3Store(S3Settings(endpoint=s3_endpoint, bucket=bucket, prefix="factory"))
