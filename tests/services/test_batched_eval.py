"""BatchedEval against the real Redis: concurrent script calls share round trips, each keeps its own reply."""

import asyncio

import pytest
from dexfactory.jobs.batched_eval import BatchedEval
from redis import Redis
from redis.asyncio import Redis as AsyncRedis
from redis.asyncio.client import Pipeline
from redis.exceptions import ConnectionError, ResponseError

from tests.services.conftest import REDIS_URL

INCR_BY = "return redis.call('INCRBY', KEYS[1], ARGV[1])"
FAILS_ON_NEGATIVE = "if tonumber(ARGV[1]) < 0 then return redis.error_reply('negative') end return ARGV[1]"


def run(coroutine):  # type: ignore[no-untyped-def]
    return asyncio.run(coroutine)


def test_concurrent_calls_go_in_few_round_trips_with_their_own_replies(
    redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    round_trips: list[int] = []
    execute = Pipeline.execute

    async def counted(pipe: Pipeline, raise_on_error: bool = True) -> list[object]:
        round_trips.append(len(pipe.command_stack))
        return await execute(pipe, raise_on_error)

    monkeypatch.setattr(Pipeline, "execute", counted)

    async def calls() -> list[int]:
        redis = AsyncRedis.from_url(REDIS_URL)
        batched = BatchedEval(redis, max_batch=16)
        try:
            return await asyncio.gather(*(batched.eval(INCR_BY, [f"n{i % 4}"], [i]) for i in range(40)))
        finally:
            await redis.aclose()

    replies = run(calls())
    # Every call ran once, atomically, in order per key: the running totals of 0..39 by i % 4.
    totals = [0, 0, 0, 0]
    expected = []
    for i in range(40):
        totals[i % 4] += i
        expected.append(totals[i % 4])
    assert replies == expected
    assert [int(redis_db.get(f"n{k}") or 0) for k in range(4)] == totals
    assert sum(round_trips) == 40 and len(round_trips) <= 4 and max(round_trips) <= 16


def test_a_failing_call_fails_alone(redis_db: Redis) -> None:
    async def calls() -> list[object]:
        redis = AsyncRedis.from_url(REDIS_URL)
        batched = BatchedEval(redis)
        try:
            coros = [batched.eval(FAILS_ON_NEGATIVE, [], [v]) for v in (1, -1, 2)]
            return await asyncio.gather(*coros, return_exceptions=True)
        finally:
            await redis.aclose()

    first, failed, last = run(calls())
    assert (first, last) == (b"1", b"2")
    assert isinstance(failed, ResponseError) and "negative" in str(failed)


def test_redis_unreachable_is_a_redis_error_for_every_call() -> None:
    async def calls() -> list[object]:
        redis = AsyncRedis.from_url("redis://127.0.0.1:1/0", socket_connect_timeout=1)
        batched = BatchedEval(redis)
        try:
            return await asyncio.gather(*(batched.eval(INCR_BY, ["k"], [1]) for _ in range(3)), return_exceptions=True)
        finally:
            await redis.aclose()

    for outcome in run(calls()):
        assert isinstance(outcome, ConnectionError)


def test_a_lone_call_is_sent_at_once(redis_db: Redis) -> None:
    async def one() -> int:
        redis = AsyncRedis.from_url(REDIS_URL)
        try:
            return int(await asyncio.wait_for(BatchedEval(redis).eval(INCR_BY, ["solo"], [5]), timeout=5))
        finally:
            await redis.aclose()

    assert run(one()) == 5


@pytest.mark.parametrize("cancel_first", [True, False])
def test_a_cancelled_caller_leaves_the_others_their_replies(redis_db: Redis, cancel_first: bool) -> None:
    async def calls() -> list[object]:
        redis = AsyncRedis.from_url(REDIS_URL)
        batched = BatchedEval(redis)
        try:
            tasks = [asyncio.create_task(batched.eval(INCR_BY, ["c"], [1])) for _ in range(3)]
            await asyncio.sleep(0)
            tasks[0 if cancel_first else 2].cancel()
            return await asyncio.gather(*tasks, return_exceptions=True)
        finally:
            await redis.aclose()

    outcomes = run(calls())
    cancelled = 0 if cancel_first else 2
    assert isinstance(outcomes[cancelled], asyncio.CancelledError)
    assert all(isinstance(o, int) for i, o in enumerate(outcomes) if i != cancelled)
