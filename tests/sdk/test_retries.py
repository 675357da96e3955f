"""Retries: connection errors, 429 and 5xx are retried with backoff, waiting what Retry-After says, and every
try of one POST carries the same Idempotency-Key (httpx.MockTransport for the logic; a real local server
for the wait itself). Waits survive transient errors and draw their progress."""

import io
import json
import threading
import time
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, ClassVar

import httpx
import pytest
from dexfactory_sdk import (
    ApiConnectionError,
    AsyncClient,
    Client,
    JobFailedError,
    RateLimitError,
    Retry,
    ServerError,
    ValidationError,
)
from dexfactory_sdk.progress import ProgressBar

JOB = "job-000000000000-00000001"
NOW = "2030-01-01T00:00:00Z"


def job_json(state: str = "queued", accepted: int = 0, attempted: int = 0, **extra: Any) -> dict[str, Any]:
    return {
        "job_id": JOB,
        "state": state,
        "dataset_id": "grasps",
        "spec": {"num_trajectories": 4},
        "progress": {"shards_total": 1, "target": 4, "accepted": accepted, "attempted": attempted, "eta_s": 3.0,
                     "yield": accepted / attempted if attempted else 0.0},
        "errors": [],
        "created_at": NOW,
        "updated_at": NOW,
        **extra,
    }  # fmt: skip


Answer = Callable[[httpx.Request], httpx.Response]


def scripted(answers: list[Answer]) -> tuple[Client, list[httpx.Request], list[float]]:
    """A client whose API answers with ``answers`` in turn; returns it, the requests seen and the sleeps."""
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return answers[min(len(seen), len(answers)) - 1](request)

    http = httpx.Client(base_url="http://api", transport=httpx.MockTransport(handler))
    client = Client("http://api", "key", http=http, retry=Retry(attempts=4, backoff_s=0.5))
    sleeps: list[float] = []
    client._sleep = sleeps.append  # type: ignore[method-assign]
    return client, seen, sleeps


def status(code: int, headers: dict[str, str] | None = None, body: Any = None) -> Answer:
    return lambda _: httpx.Response(code, headers=headers, json=body if body is not None else {"detail": "busy"})


def down(request: httpx.Request) -> httpx.Response:
    raise httpx.ConnectError("connection refused", request=request)


def test_a_post_is_retried_with_one_idempotency_key_honouring_retry_after() -> None:
    client, seen, sleeps = scripted(
        [status(429, {"Retry-After": "7"}), down, status(503), status(202, body=job_json())]
    )
    job = client.create_job({"num_trajectories": 4})
    assert job.job_id == JOB and job.progress.target == 4
    keys = {r.headers["Idempotency-Key"] for r in seen}
    assert len(seen) == 4 and len(keys) == 1 and all(r.headers["Authorization"] == "Bearer key" for r in seen)
    assert sleeps[0] == 7.0  # what Retry-After said
    assert 0.5 <= sleeps[1] <= 1.0 and 1.0 <= sleeps[2] <= 2.0  # backoff from 0.5 s, doubling, jittered
    client.create_job({"num_trajectories": 4})
    assert seen[-1].headers["Idempotency-Key"] not in keys  # a new call, a new key
    client.create_job({"num_trajectories": 4}, idempotency_key="mine")
    assert seen[-1].headers["Idempotency-Key"] == "mine"


def test_retries_end_in_a_typed_error() -> None:
    client, seen, _ = scripted([status(429, {"Retry-After": "1"})])
    with pytest.raises(RateLimitError) as busy:
        client.create_job({})
    assert busy.value.retry_after == 1.0 and len(seen) == 4
    client, seen, _ = scripted([down])
    with pytest.raises(ApiConnectionError):
        client.get_job(JOB)
    assert len(seen) == 4


def test_a_post_the_server_does_not_deduplicate_is_not_repeated_after_a_5xx() -> None:
    """A policy POST that got a 503 may have made the policy: no retry. Refused (429) or never sent: retried."""
    client, seen, _ = scripted([status(503)])
    with pytest.raises(ServerError):
        client.create_policy({"total_timesteps": 1024})
    assert len(seen) == 1
    policy = {"policy_id": "pol-000000000000-00000001", "status": "queued", "spec": {}, "created_at": NOW}
    client, seen, _ = scripted([down, status(429, {"Retry-After": "0"}), status(202, body=policy)])
    assert client.create_policy({"total_timesteps": 1024}).status == "queued" and len(seen) == 3
    assert len({r.headers["Idempotency-Key"] for r in seen}) == 1


def test_a_422_is_not_retried_and_names_the_field_and_range() -> None:
    detail = [{"loc": ["body", "num_trajectories"], "msg": "Input should be less than or equal to 100000",
               "type": "less_than_equal", "input": 10**6, "ctx": {"le": 100000}}]  # fmt: skip
    client, seen, _ = scripted([status(422, body={"detail": detail})])
    with pytest.raises(ValidationError) as invalid:
        client.create_job({"num_trajectories": 10**6})
    assert len(seen) == 1
    assert invalid.value.fields == ["num_trajectories"] and invalid.value.errors[0].allowed == "≤ 100000"
    assert str(invalid.value) == "422: num_trajectories: Input should be less than or equal to 100000"


def test_per_call_timeouts_reach_the_request() -> None:
    client, seen, _ = scripted([status(200, body=job_json())])
    client.get_job(JOB, timeout=1.5)
    client.get_job(JOB)
    assert seen[0].extensions["timeout"]["read"] == 1.5 and seen[1].extensions["timeout"]["read"] == 5.0


def test_a_wait_survives_transient_errors_and_draws_progress(capsys: pytest.CaptureFixture[str]) -> None:
    client, seen, sleeps = scripted(
        [
            status(200, body=job_json("running", 1, 3)),
            down, down, down, down,  # one poll's every try
            status(503),
            status(200, body=job_json("running", 3, 5)),
            status(200, body=job_json("succeeded", 4, 6)),
        ]
    )  # fmt: skip
    job = client.get_job(JOB).wait(progress=True, poll_s=0.25)
    assert job.state == "succeeded" and job.progress.accepted == 4
    err = capsys.readouterr().err
    assert f"job {JOB}" in err and "succeeded: 4/4 accepted · 6 attempts · yield 67%" in err
    assert len(seen) == 8 and sleeps.count(0.25) == 2  # a poll that failed every try did not end the wait


def test_a_failed_job_raises_with_its_errors() -> None:
    client, _, _ = scripted([status(200, body=job_json("failed", errors=["shard 0: boom"]))])
    with pytest.raises(JobFailedError, match="shard 0: boom") as failed:
        client.wait_for_job(JOB)
    assert failed.value.job.state == "failed"


class _Busy(BaseHTTPRequestHandler):
    """429 with Retry-After: 1 on the first request, then the job."""

    hits: ClassVar[list[tuple[float, str]]] = []

    def do_GET(self) -> None:
        _Busy.hits.append((time.monotonic(), self.headers.get("Idempotency-Key", "")))
        if len(_Busy.hits) == 1:
            self.send_response(429)
            self.send_header("Retry-After", "1")
            body = b'{"detail": "busy"}'
        else:
            self.send_response(200)
            body = json.dumps(job_json()).encode()
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: object) -> None:
        pass


@pytest.fixture
def busy_server() -> Iterator[str]:
    _Busy.hits = []
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Busy)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_port}"
    server.shutdown()
    server.server_close()


def test_retry_after_is_waited_for_real(busy_server: str) -> None:
    with Client(busy_server, "key") as client:
        assert client.get_job(JOB).job_id == JOB
    (first, _), (second, _) = _Busy.hits
    assert second - first >= 1.0


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.mark.anyio
async def test_the_async_client_retries_too(busy_server: str) -> None:
    async with AsyncClient(busy_server, "key") as client:
        job = await client.get_job(JOB)
    assert job.job_id == JOB and job.progress.target == 4
    (first, _), (second, _) = _Busy.hits
    assert second - first >= 1.0


def test_progress_bar_lines() -> None:
    stream = io.StringIO()
    bar = ProgressBar("job x", stream=stream, min_interval_s=0)
    bar.update(0.5, "running")
    bar.close(1.0, "succeeded")
    assert stream.getvalue().splitlines() == [
        "job x [############............]  50% running",
        "job x [########################] 100% succeeded",
    ]
