"""Open a store from a URI: a local path (or file://…) or s3://bucket/prefix.

For s3:// the endpoint and credentials come from the environment: DEXFACTORY_S3_ENDPOINT (host:port),
DEXFACTORY_S3_ACCESS_KEY, DEXFACTORY_S3_SECRET_KEY, DEXFACTORY_S3_SECURE (true/false),
DEXFACTORY_S3_PUBLIC_ENDPOINT, DEXFACTORY_S3_REGION.
"""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import urlparse

from dexfactory.storage.base import ObjectStore
from dexfactory.storage.local import LocalStore
from dexfactory.storage.s3 import S3Settings, S3Store


def s3_settings_from_env(bucket: str, prefix: str) -> S3Settings:
    endpoint = os.environ.get("DEXFACTORY_S3_ENDPOINT")
    if not endpoint:
        raise ValueError("s3:// URIs need DEXFACTORY_S3_ENDPOINT (host:port of the S3 server) in the environment")
    return S3Settings(
        endpoint=endpoint,
        bucket=bucket,
        prefix=prefix,
        access_key=os.environ.get("DEXFACTORY_S3_ACCESS_KEY", "minioadmin"),
        secret_key=os.environ.get("DEXFACTORY_S3_SECRET_KEY", "minioadmin"),
        secure=os.environ.get("DEXFACTORY_S3_SECURE", "false").lower() in {"1", "true", "yes"},
        region=os.environ.get("DEXFACTORY_S3_REGION", "us-east-1"),
        public_endpoint=os.environ.get("DEXFACTORY_S3_PUBLIC_ENDPOINT") or None,
    )


def open_store(uri: str | Path, s3: S3Settings | None = None) -> ObjectStore:
    """The store a URI names. Local folders are created if missing. For s3:// URIs, ``s3`` (endpoint,
    credentials) is used when given, else the DEXFACTORY_S3_* environment."""
    text = str(uri)
    parsed = urlparse(text)
    if parsed.scheme == "s3":
        if not parsed.netloc:
            raise ValueError(f"{text!r}: an S3 URI looks like s3://bucket/prefix")
        return S3Store(s3 or s3_settings_from_env(parsed.netloc, parsed.path.strip("/")))
    if parsed.scheme == "file":
        return LocalStore(Path(parsed.path))
    if parsed.scheme and len(parsed.scheme) > 1:
        raise ValueError(f"{text!r}: unsupported scheme {parsed.scheme!r}; use a local path or s3://bucket/prefix")
    return LocalStore(Path(text))
