"""Exceptions carrying the API's own error detail."""

from __future__ import annotations

from typing import Any

import httpx


class ApiError(RuntimeError):
    """The API answered with an error. ``detail`` is the API's ``detail`` field (a string, or for
    validation errors the list of ``{loc, msg, type}``)."""

    def __init__(self, status_code: int, detail: Any, response: httpx.Response | None = None) -> None:
        self.status_code, self.detail, self.response = status_code, detail, response
        super().__init__(f"{status_code}: {self.message}")

    @property
    def message(self) -> str:
        if isinstance(self.detail, list):
            return "; ".join(
                f"{'.'.join(str(p) for p in e.get('loc', [])[1:]) or 'request'}: {e.get('msg')}" for e in self.detail
            )
        return str(self.detail)


class AuthenticationError(ApiError):
    """401: no API key, or not a valid one."""


class NotFoundError(ApiError):
    """404: no such job, dataset or policy (for this tenant)."""


class ConflictError(ApiError):
    """409: e.g. the dataset exists and append is false, or the job has already ended."""


class ValidationError(ApiError):
    """422: a value out of range; ``errors`` lists each with its field (``loc``) and message."""

    @property
    def errors(self) -> list[dict[str, Any]]:
        return self.detail if isinstance(self.detail, list) else [{"loc": [], "msg": str(self.detail)}]


class ServiceUnavailableError(ApiError):
    """503: Redis or the object store is unreachable from the API."""


class JobFailedError(RuntimeError):
    """``wait_for_job`` saw the job end without succeeding."""

    def __init__(self, job: dict[str, Any]) -> None:
        self.job = job
        errors = "; ".join(job.get("errors") or []) or "no error recorded"
        super().__init__(f"job {job['job_id']} {job['state']}: {errors}")


_BY_STATUS: dict[int, type[ApiError]] = {
    401: AuthenticationError,
    404: NotFoundError,
    409: ConflictError,
    422: ValidationError,
    503: ServiceUnavailableError,
}


def raise_for_response(response: httpx.Response) -> None:
    if response.is_success:
        return
    try:
        detail: Any = response.json().get("detail", response.text)
    except ValueError:
        detail = response.text
    raise _BY_STATUS.get(response.status_code, ApiError)(response.status_code, detail, response)
