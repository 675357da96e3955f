"""Lua script calls of concurrent requests, sent to Redis together: one round trip per batch.

Why: with redis-py's asyncio client a lone ``EVAL`` costs ~0.3 ms of the API's CPU, most of it the client's
per-round-trip machinery; in a pipeline of eight the same call costs ~0.06 ms. Under load POST /jobs spent a
third of its time there. Each call stays its own atomic script run; only the round trip is shared. While one
batch is in flight the calls that arrive meanwhile wait and form the next one (group commit), so an idle
server sends each call at once and a busy one sends them in batches as large as the load makes them.
"""

from __future__ import annotations

import asyncio
from typing import Any

from redis.asyncio import Redis as AsyncRedis

#: Calls one round trip carries at most (bounds a batch's reply size and its wait behind the first call).
MAX_BATCH = 64


class BatchedEval:
    def __init__(self, redis: AsyncRedis, max_batch: int = MAX_BATCH) -> None:
        self.redis, self.max_batch = redis, max_batch
        self._waiting: list[tuple[tuple[bytes | str | int, ...], asyncio.Future[Any]]] = []
        self._sender: asyncio.Task[None] | None = None

    async def eval(self, script: str, keys: list[str], args: list[bytes | str | int]) -> Any:
        """``EVAL script len(keys) *keys *args``: the reply, or the error (a ``RedisError``) it raised."""
        future: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._waiting.append(((script, len(keys), *keys, *args), future))
        if self._sender is None:
            self._sender = asyncio.create_task(self._send())
        return await future

    async def _send(self) -> None:
        batch: list[tuple[tuple[bytes | str | int, ...], asyncio.Future[Any]]] = []
        try:
            while self._waiting:
                batch, self._waiting = self._waiting[: self.max_batch], self._waiting[self.max_batch :]
                pipe = self.redis.pipeline(transaction=False)
                for command, _ in batch:
                    pipe.eval(*command)  # type: ignore[arg-type]
                try:
                    replies = await pipe.execute(raise_on_error=False)
                except Exception as exc:  # the round trip failed (Redis down): every call in it did
                    for _, future in batch:
                        if not future.done():
                            future.set_exception(exc)
                    continue
                for (_, future), reply in zip(batch, replies, strict=True):
                    if future.done():  # its request was cancelled (the client went away)
                        continue
                    if isinstance(reply, Exception):
                        future.set_exception(reply)
                    else:
                        future.set_result(reply)
        finally:  # cancelled (the app is stopping): no caller may wait forever
            for _, future in [*batch, *self._waiting]:
                future.cancel()
            self._waiting = []
            self._sender = None
