"""Object storage: one interface, a local-folder backend (the embedded default) and an S3 backend."""

from dexfactory.storage.base import ObjectNotFoundError, ObjectStore, StorageError
from dexfactory.storage.local import LocalStore
from dexfactory.storage.s3 import S3Settings, S3Store
from dexfactory.storage.uri import open_store

__all__ = [
    "LocalStore",
    "ObjectNotFoundError",
    "ObjectStore",
    "S3Settings",
    "S3Store",
    "StorageError",
    "open_store",
]
