"""A small Python client of the dexfactory API (httpx): jobs, datasets, policies, downloads.

from dexfactory_sdk import Client
with Client("http://127.0.0.1:8000", api_key) as client:
    job = client.create_job({"num_trajectories": 16, "dataset": {"id": "grasps"}})
    job = client.wait_for_job(job["job_id"], on_progress=print)
    client.download_dataset("grasps", "out/grasps")
"""

from dexfactory_sdk.client import Client
from dexfactory_sdk.errors import (
    ApiError,
    AuthenticationError,
    ConflictError,
    JobFailedError,
    NotFoundError,
    ServiceUnavailableError,
    ValidationError,
)

__all__ = [
    "ApiError",
    "AuthenticationError",
    "Client",
    "ConflictError",
    "JobFailedError",
    "NotFoundError",
    "ServiceUnavailableError",
    "ValidationError",
]
