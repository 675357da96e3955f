"""A 422's field errors read as the field, the message and the allowed range; an id that no URL path can carry is
refused before anything is sent, and any other goes into the path as one encoded segment."""

import httpx
import pytest
from dexfactory_sdk import AsyncClient, Client, InvalidIdError, NotFoundError
from dexfactory_sdk.errors import FieldError


def test_a_bound_is_named_unless_the_message_already_says_it() -> None:
    low = FieldError.parse(
        {"loc": ["body", "num_trajectories"], "msg": "Input should be greater than or equal to 1", "ctx": {"ge": 1}}
    )
    assert str(low) == "num_trajectories: Input should be greater than or equal to 1"
    terse = FieldError.parse({"loc": ["body", "seed"], "msg": "Value error, out of range", "ctx": {"le": 2147483647}})
    assert str(terse) == "seed: Value error, out of range (allowed: ≤ 2147483647)"
    message = "String should match pattern '^[a-z]+$'"
    pattern = FieldError.parse({"loc": ["body", "dataset", "id"], "msg": message, "ctx": {"pattern": "^[a-z]+$"}})
    assert str(pattern) == "dataset.id: String should match pattern '^[a-z]+$'"


# Ids in URL paths: one percent-encoded segment each, and refused before sending when no path can carry them.


def _recording() -> tuple[httpx.MockTransport, list[httpx.Request]]:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(404, json={"detail": "no such thing"})

    return httpx.MockTransport(handler), seen


def test_an_id_is_one_encoded_path_segment() -> None:
    transport, seen = _recording()
    client = Client("http://api", "key", http=httpx.Client(base_url="http://api", transport=transport))
    for call in (client.get_job, client.cancel_job, client.get_dataset, client.get_policy, client.get_evaluation):
        with pytest.raises(NotFoundError):
            call("a?b#c%d e")  # the query, the fragment and an escape would each change what is asked for
    paths = [r.url.raw_path for r in seen]
    assert paths == [
        b"/jobs/a%3Fb%23c%25d%20e",
        b"/jobs/a%3Fb%23c%25d%20e/cancel",
        b"/datasets/a%3Fb%23c%25d%20e",
        b"/policies/a%3Fb%23c%25d%20e",
        b"/evaluations/a%3Fb%23c%25d%20e",
    ]
    assert all(r.url.query == b"" for r in seen)


@pytest.mark.parametrize("bad", ["", ".", "..", "teleop/episodes", "teleop/../teleop2"])
def test_an_id_no_path_can_carry_is_refused_before_sending(bad: str) -> None:
    transport, seen = _recording()
    client = Client("http://api", "key", http=httpx.Client(base_url="http://api", transport=transport))
    calls = (
        client.get_job, client.cancel_job, client.get_dataset, client.dataset_files, client.fit_skill_distribution,
        client.get_policy, client.get_bc_run, client.cancel_bc_run, client.get_evaluation, client.cancel_evaluation,
    )  # fmt: skip
    for call in calls:
        with pytest.raises(InvalidIdError, match="id") as refused:
            call(bad)
        assert isinstance(refused.value, ValueError)
    assert seen == []  # nothing was sent


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.mark.anyio
async def test_the_async_client_encodes_and_refuses_ids_alike() -> None:
    transport, seen = _recording()
    http = httpx.AsyncClient(base_url="http://api", transport=transport)
    async with AsyncClient("http://api", "key", http=http) as client:
        with pytest.raises(NotFoundError):
            await client.get_dataset("a?b")
        for bad in ("", "x/../y", ".."):
            with pytest.raises(InvalidIdError):
                await client.get_job(bad)
            with pytest.raises(InvalidIdError):
                await client.cancel_evaluation(bad)
    assert [r.url.raw_path for r in seen] == [b"/datasets/a%3Fb"]
