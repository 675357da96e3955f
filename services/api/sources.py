"""Where a tenant's imports come from: a folder under the server's import root (``local:<path>``), or an S3
prefix read with the server's S3 endpoint and credentials (``s3://bucket/prefix``), never the factory's own
store (another tenant's data, its checkpoints). Datasets are imported from a folder, objects from a file."""

from __future__ import annotations

from pathlib import PurePosixPath
from urllib.parse import urlparse

from dexfactory.datasets.importer import DatasetImportError, ImportSourceError, local_source
from dexfactory.storage.base import ObjectStore
from dexfactory.storage.local import LocalStore
from dexfactory.storage.s3 import S3Store

from services.api.context import ServiceContext


def in_factory_store(ctx: ServiceContext, bucket: str, prefix: str) -> bool:
    """Whether an s3:// source overlaps the factory's own store (inside its prefix, or above it)."""
    store = urlparse(ctx.settings.store_uri)
    if store.scheme != "s3" or bucket != store.netloc:
        return False
    ours = [p for p in store.path.split("/") if p]
    theirs = [p for p in prefix.split("/") if p not in ("", ".")]
    n = min(len(ours), len(theirs))
    return ".." in theirs or ours[:n] == theirs[:n]


def source_store(ctx: ServiceContext, source: str) -> ObjectStore:
    """The store an import's ``source`` names: a folder under the import root, or an S3 prefix read with
    the server's S3 endpoint and credentials."""
    if source.startswith("local:"):
        return LocalStore(local_source(ctx.settings.import_root, source.removeprefix("local:")))
    if not ctx.settings.s3_endpoint:
        raise DatasetImportError(["s3:// sources need the server's S3 endpoint (DEXFACTORY_S3_ENDPOINT)"])
    bucket, _, prefix = source.removeprefix("s3://").partition("/")
    if in_factory_store(ctx, bucket, prefix):  # read with the server's credentials: no tenant may copy the
        # factory's own objects (another tenant's datasets, its checkpoints) into its datasets
        raise DatasetImportError([f"source {source}: the factory's own store cannot be imported from"])
    s3 = ctx.settings.s3_settings().model_copy(update={"bucket": bucket, "prefix": prefix.strip("/")})
    try:
        return S3Store(s3, create_bucket=False)
    except ValueError as exc:  # minio's own check of the bucket name
        raise DatasetImportError([f"source {source}: {exc}"]) from None


def source_file(ctx: ServiceContext, source: str) -> tuple[ObjectStore, str]:
    """The store holding the file ``source`` names (``local:<path>/<file>``, ``s3://bucket/<key>``) and the
    file's key in it."""
    scheme = "local:" if source.startswith("local:") else "s3://"
    rest = source.removeprefix(scheme)
    if scheme == "s3://":
        bucket, _, key = rest.partition("/")
        if not bucket or not key:
            raise ImportSourceError([f"source {source}: give the bucket and the file's key (s3://bucket/…/mug.stl)"])
    path = PurePosixPath(rest)
    if not path.name or path.name in (".", "..") or rest.endswith("/"):
        raise ImportSourceError([f"source {source}: name a file (…/mug.stl)"])
    folder = str(path.parent) if str(path.parent) not in ("", ".") else "."
    return source_store(ctx, f"{scheme}{folder}"), path.name
