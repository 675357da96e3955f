"""The SDK against the real app (Redis + S3): calls, pagination and exceptions that carry the API's detail."""

import pytest
from dexfactory.datasets.spec import DatasetTarget, GenerationSpec
from dexfactory_sdk import AuthenticationError, Client, ConflictError, NotFoundError, ValidationError
from fastapi.testclient import TestClient

from tests.services.conftest import KEYS, job_body


@pytest.fixture
def sdk(client: TestClient) -> Client:
    return Client("http://testserver", KEYS["alpha"], http=client)


def test_jobs_round_trip(sdk: Client) -> None:
    created = [sdk.create_job(job_body(dataset={"id": f"d{i}"}))["job_id"] for i in range(3)]
    typed = sdk.create_job(GenerationSpec(num_trajectories=2, dataset=DatasetTarget(id="typed")))
    assert sdk.get_job(typed["job_id"])["spec"]["num_trajectories"] == 2
    assert [j["job_id"] for j in sdk.list_jobs(page_size=2)] == [typed["job_id"], *created[::-1]]
    assert sdk.cancel_job(created[0])["state"] == "cancelled"
    assert [j["job_id"] for j in sdk.list_jobs(state="cancelled")] == [created[0]]
    again = sdk.create_job(job_body(dataset={"id": "d0"}), idempotency_key="k1")
    assert sdk.create_job(job_body(dataset={"id": "d0"}), idempotency_key="k1")["job_id"] == again["job_id"]
    policy = sdk.create_policy({"total_timesteps": 1024})
    assert sdk.get_policy(policy["policy_id"])["status"] == "queued"
    assert [p["policy_id"] for p in sdk.list_policies()] == [policy["policy_id"]]
    assert list(sdk.list_datasets()) == []


def test_errors_carry_the_detail(sdk: Client, client: TestClient) -> None:
    with pytest.raises(ValidationError) as invalid:
        sdk.create_job(job_body(object_distribution={"eps1": {"kind": "constant", "value": 3}}))
    assert invalid.value.status_code == 422 and "(0, 2]" in invalid.value.errors[0]["msg"]
    assert str(invalid.value).startswith("422: object_distribution: Value error, eps1")
    with pytest.raises(NotFoundError, match="no job 'job-000000000000-00000000'"):
        sdk.get_job("job-000000000000-00000000")
    job = sdk.create_job(job_body())
    sdk.cancel_job(job["job_id"])
    with pytest.raises(ConflictError, match="already cancelled"):
        sdk.cancel_job(job["job_id"])
    with pytest.raises(AuthenticationError, match="invalid API key"):
        Client("http://testserver", "wrong", http=client).list_jobs().__next__()
