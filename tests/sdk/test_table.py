"""The resource table drives both clients and the handles: every row's operations are methods of ``Client``
(answering) and ``AsyncClient`` (coroutines), with the public signatures, and a handle can do what its row can."""

import inspect

import pytest
from dexfactory_sdk import AsyncClient, AsyncJob, Client, Job, Policy
from dexfactory_sdk.table import TABLE, Resource

NOW = "2030-01-01T00:00:00Z"


def operations(row: Resource) -> list[str]:
    made = ["create"] if row.spec is not None else []
    return [*made, "get", "list", *(["cancel"] if row.cancel else []), *(["wait"] if row.wait else [])]


@pytest.mark.parametrize("row", TABLE, ids=lambda row: row.name)
def test_every_operation_of_a_row_is_a_method_of_both_clients(row: Resource) -> None:
    for op in operations(row):
        sync, aio = getattr(Client, row.method(op)), getattr(AsyncClient, row.method(op))
        assert inspect.signature(sync) == inspect.signature(aio)
        assert inspect.iscoroutinefunction(aio) is (op != "list") and not inspect.iscoroutinefunction(sync)
    assert hasattr(Client, row.method("cancel")) is row.cancel
    assert set(row.handles) == ({False, True} if row.wait else set())  # what runs on the server has handles


def test_the_public_signatures() -> None:
    signatures = {
        Client.create_job: "(self, spec, *, idempotency_key=None, timeout=None)",
        Client.create_policy: "(self, spec, *, timeout=None)",
        Client.get_bc_run: "(self, run_id, *, timeout=None)",
        Client.list_jobs: "(self, *, state=None, page_size=20)",
        Client.list_bc_runs: "(self, *, status=None, page_size=20)",
        Client.list_datasets: "(self, *, page_size=20)",
        Client.wait_for_job: "(self, job, *, progress=False, timeout=None, poll_s=1.0, on_progress=None, "
        "raise_on_failure=True)",
        Client.wait_for_evaluation: "(self, evaluation, *, progress=False, timeout=None, poll_s=2.0, "
        "on_progress=None, raise_on_failure=True)",
        Client.dataset_files: "(self, dataset_id, *, timeout=None)",
        Client.health: "(self, *, timeout=None)",
    }
    assert {f.__name__: str(inspect.signature(f)) for f in signatures} == {f.__name__: s for f, s in signatures.items()}
    with pytest.raises(TypeError):
        Client("http://api", "key").get_job("a", "b")  # type: ignore[call-arg]


def test_a_handle_does_what_its_row_does() -> None:
    assert hasattr(Job, "cancel") and hasattr(AsyncJob, "cancel") and not hasattr(Policy, "cancel")
    assert inspect.iscoroutinefunction(AsyncJob.wait) and not inspect.iscoroutinefunction(Job.wait)
    with pytest.raises(RuntimeError, match="not bound to a client"):
        Job.model_validate(
            {"job_id": "job-1", "state": "queued", "dataset_id": "d", "spec": {}, "created_at": NOW,
             "updated_at": NOW, "progress": {"target": 1, "shards_total": 1}}
        ).refresh()  # fmt: skip
