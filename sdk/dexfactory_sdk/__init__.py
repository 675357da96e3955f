"""The Python SDK of the dexfactory API: typed models, retries, waits with progress, dataset downloads.

    from dexfactory_sdk import Client, models

    with Client("http://127.0.0.1:8000", api_key) as client:
        job = client.create_job(models.GenerationSpec(num_trajectories=16, dataset=models.DatasetTarget(id="grasps")))
        job = job.wait(progress=True)
        client.download_dataset("grasps", "out/grasps")

Light on purpose: httpx and pydantic only (no simulator, renderer or learner). ``sdk/README.md`` has more.
"""

from dexfactory_sdk import models
from dexfactory_sdk._base import Retry
from dexfactory_sdk.aio import AsyncClient
from dexfactory_sdk.client import Client
from dexfactory_sdk.download import DownloadReport
from dexfactory_sdk.errors import (
    ApiConnectionError,
    ApiError,
    AuthenticationError,
    BadRequestError,
    ChecksumMismatchError,
    ConflictError,
    DexfactoryError,
    DownloadError,
    FieldError,
    InvalidIdError,
    JobFailedError,
    NotFoundError,
    NotSupportedError,
    PermissionDeniedError,
    RateLimitError,
    ResourceFailedError,
    ServerError,
    ServiceUnavailableError,
    ValidationError,
    WaitTimeoutError,
)
from dexfactory_sdk.resources import (
    AsyncBCRun,
    AsyncEvaluation,
    AsyncJob,
    AsyncObject,
    AsyncPaginator,
    AsyncPolicy,
    BCRun,
    Evaluation,
    Job,
    Object,
    Paginator,
    Policy,
)

__version__ = "0.2.0"

__all__ = [
    "ApiConnectionError",
    "ApiError",
    "AsyncBCRun",
    "AsyncClient",
    "AsyncEvaluation",
    "AsyncJob",
    "AsyncObject",
    "AsyncPaginator",
    "AsyncPolicy",
    "AuthenticationError",
    "BCRun",
    "BadRequestError",
    "ChecksumMismatchError",
    "Client",
    "ConflictError",
    "DexfactoryError",
    "DownloadError",
    "DownloadReport",
    "Evaluation",
    "FieldError",
    "InvalidIdError",
    "Job",
    "JobFailedError",
    "NotFoundError",
    "NotSupportedError",
    "Object",
    "Paginator",
    "PermissionDeniedError",
    "Policy",
    "RateLimitError",
    "ResourceFailedError",
    "Retry",
    "ServerError",
    "ServiceUnavailableError",
    "ValidationError",
    "WaitTimeoutError",
    "models",
]
