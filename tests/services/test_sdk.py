"""The SDK against the real app (Redis + S3): typed calls and answers, pagination, idempotent POSTs and the
typed errors the API's own answers become; and sdk/README.md's example, run as printed against the real stack
(API and a sim worker as processes)."""

import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from dexfactory.settings import Settings
from dexfactory_sdk import (
    AuthenticationError,
    BadRequestError,
    Client,
    ConflictError,
    Job,
    NotFoundError,
    NotSupportedError,
    RateLimitError,
    Retry,
    ValidationError,
    models,
)
from dexfactory_sdk.errors import error_for
from fastapi.testclient import TestClient
from redis import Redis

from services.local_stack import ProcessGroup, api_command, settings_env, sim_env, wait_until_listening, worker_command
from tests.conftest import free_port
from tests.services.conftest import KEYS, auth, job_body

STACK_REDIS = "redis://127.0.0.1:6379/12"
README = Path(__file__).resolve().parents[2] / "sdk/README.md"


@pytest.fixture
def sdk(client: TestClient) -> Client:
    return Client("http://testserver", KEYS["alpha"], http=client)


def test_jobs_round_trip_typed(sdk: Client) -> None:
    created = [sdk.create_job(job_body(dataset={"id": f"d{i}"})).job_id for i in range(3)]
    assert [j.job_id for j in sdk.list_jobs()] == created[::-1]
    typed = sdk.create_job(models.GenerationSpec(num_trajectories=2, dataset=models.DatasetTarget(id="typed")))
    assert isinstance(typed, Job) and typed.state == "queued" and typed.progress.target == 2
    assert sdk.get_job(typed.job_id).spec.num_trajectories == 2
    assert typed.refresh().spec.dataset == models.DatasetTarget(id="typed")
    assert typed.cancel().state == "cancelled"
    assert [j.state for j in sdk.list_jobs(state="cancelled")] == ["cancelled"]


def test_pagination_walks_every_page(sdk: Client) -> None:
    ids = [sdk.create_job(job_body(dataset={"id": f"p{i}"})).job_id for i in range(5)]
    pages = list(sdk.list_jobs(page_size=2).pages())
    assert [len(p) for p in pages] == [2, 2, 1]
    assert [j.job_id for j in sdk.list_jobs(page_size=2)] == ids[::-1]  # newest first
    policy = sdk.create_policy(models.TrainingSpec(total_timesteps=1024))
    assert sdk.get_policy(policy.policy_id).status == "queued"
    assert [p.policy_id for p in sdk.list_policies(page_size=1)] == [policy.policy_id]
    assert list(sdk.list_datasets()) == [] and list(sdk.list_bc_runs()) == [] and list(sdk.list_evaluations()) == []


def test_a_replayed_idempotency_key_answers_the_same_job(sdk: Client) -> None:
    first = sdk.create_job(job_body(dataset={"id": "once"}), idempotency_key="k1")
    again = sdk.create_job(job_body(dataset={"id": "once"}), idempotency_key="k1")
    assert again.job_id == first.job_id and first.idempotency_key == "k1"
    with pytest.raises(ValidationError) as reused:
        sdk.create_job(job_body(dataset={"id": "other"}), idempotency_key="k1")
    assert reused.value.fields == ["Idempotency-Key"]


def test_errors_are_typed_and_name_the_field(sdk: Client, client: TestClient) -> None:
    with pytest.raises(ValidationError) as invalid:
        sdk.create_job(job_body(num_trajectories=0))
    error = invalid.value.errors[0]
    assert (error.field, error.where, error.allowed) == ("num_trajectories", "body", "≥ 1")
    assert str(invalid.value) == "422: num_trajectories: Input should be greater than or equal to 1"
    with pytest.raises(ValidationError) as invalid:
        sdk.create_job(job_body(object_distribution={"eps1": {"kind": "constant", "value": 3}}))
    # The kind of p(φ) it was read as is in the path, as a distribution's kind is (object_distribution.eps1.uniform).
    assert invalid.value.fields == ["object_distribution.superquadric"] and "(0, 2]" in invalid.value.errors[0].msg
    with pytest.raises(NotFoundError, match="no job 'job-000000000000-00000000'"):
        sdk.get_job("job-000000000000-00000000")
    job = sdk.create_job(job_body())
    sdk.cancel_job(job.job_id)
    with pytest.raises(ConflictError, match="already cancelled"):
        sdk.cancel_job(job.job_id)
    with pytest.raises(AuthenticationError, match="invalid API key"):
        next(iter(Client("http://testserver", "wrong", http=client).list_jobs()))
    unreadable = client.post(
        "/jobs", content=b'{"num_trajectories": 4,', headers={**auth(), "content-type": "application/json"}
    )
    assert unreadable.status_code == 400, unreadable.text
    assert unreadable.json()["detail"].startswith("the body is not readable JSON (")
    assert isinstance(error_for(unreadable), BadRequestError)
    as_text = client.post(
        "/jobs", content=json.dumps(job_body()).encode(), headers={**auth(), "content-type": "text/plain"}
    )
    assert as_text.status_code == 422 and "Content-Type: application/json" in as_text.json()["detail"][0]["msg"]


def test_backpressure_is_a_rate_limit_error_with_retry_after(settings: Settings) -> None:
    from services.api.main import create_app

    tight = settings.model_copy(update={"max_pending_shards_per_tenant": 2, "busy_retry_after_s": 7})
    with TestClient(create_app(tight)) as client:
        sdk = Client("http://testserver", KEYS["alpha"], http=client, retry=Retry(attempts=1))
        sdk.create_job(job_body(dataset={"id": "a"}))  # two shards
        with pytest.raises(RateLimitError) as busy:
            sdk.create_job(job_body(dataset={"id": "b"}))
    assert busy.value.status_code == 429 and busy.value.retry_after == 7.0


def test_a_local_store_server_has_no_downloads(settings: Settings, tmp_path: Path) -> None:
    from services.api.main import create_app

    local = settings.model_copy(update={"store_uri": str(tmp_path / "store")})
    with TestClient(create_app(local)) as client:
        sdk = Client("http://testserver", KEYS["alpha"], http=client)
        with pytest.raises(NotSupportedError, match="local folder"):
            sdk.download_dataset("grasps", tmp_path / "out")


@pytest.fixture
def stack(settings: Settings, tmp_path: Path) -> Iterator[str]:
    """The API and one sim worker as processes; everything started is stopped (and checked stopped). On a
    Redis database of its own (12), so service tests that flush theirs (13) meanwhile cannot touch its queue."""
    own = settings.model_copy(update={"redis_url": STACK_REDIS})
    Redis.from_url(STACK_REDIS).flushdb()
    group = ProcessGroup(tmp_path / "state")
    env = {**settings_env(own), **sim_env()}
    port = free_port()
    try:
        group.start("api", api_command(port), env)
        group.start("sim-worker-0", worker_command("sim"), env)
        wait_until_listening(port)
        yield f"http://127.0.0.1:{port}"
    finally:
        group.stop()
        Redis.from_url(STACK_REDIS).flushdb()
        assert group.running() == []


@pytest.mark.slow
def test_the_readme_example_runs_against_the_real_stack(stack: str, tmp_path: Path) -> None:
    (example,) = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    script = tmp_path / "example.py"
    script.write_text(example)
    env = {**os.environ, "DEXFACTORY_API_URL": stack, "DEXFACTORY_API_KEY": KEYS["alpha"]}
    done = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "2 accepted of" in done.stdout and "sdk-example 2 episodes" in done.stdout
    assert "job job-" in done.stderr and "succeeded: 2/2 accepted" in done.stderr  # the progress bar
    folder = tmp_path / "downloads/sdk-example"
    assert (folder / "manifest.json").is_file() and (folder / "meta/info.json").is_file()
    from dexfactory.datasets import open as open_dataset

    assert open_dataset(folder).num_episodes == 2
