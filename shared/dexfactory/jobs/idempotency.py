"""Idempotency-Key claims: the first request with a key makes the resource, a later one with the same key
and body gets it back, one with another body is refused.

A claim is ``SET NX`` of ``{"id", "request_hash"}`` in Redis, per tenant and kind of resource, for the key's
lifetime. A claim whose request died before its resource was written (older than ``CLAIM_GRACE_S`` with no
resource) is taken over, so a key is never stuck for its whole lifetime.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from typing import Any, TypeVar

from redis import Redis
from redis.exceptions import WatchError

from dexfactory.jobs.redis_keys import idempotency_slot
from dexfactory.runs import new_run_id, run_age_s

T = TypeVar("T")

#: Seconds a replay waits for the resource another request with the same key is still creating.
REPLAY_WAIT_S = 5.0
#: Seconds after which a claim whose resource does not exist counts as abandoned by its request (which has
#: long timed out by then).
CLAIM_GRACE_S = 60.0


class KeyReusedError(ValueError):
    """The key was used with another request body."""


class KeyBusyError(RuntimeError):
    """A request with the key is still creating its resource: retry in a moment."""


Claim = dict[str, Any]


class IdempotencyKeys:
    """Claims of one kind of resource (``kind``: "job", "bc"; also the prefix of its ids)."""

    def __init__(self, redis: Redis, kind: str, ttl_s: int) -> None:
        self.redis, self.kind, self.ttl_s = redis, kind, ttl_s

    def create(
        self,
        tenant: str,
        key: str,
        request_hash: str,
        *,
        make: Callable[[str], T],
        find: Callable[[str], T | None],
        durable: Callable[[], Claim | None] = lambda: None,
    ) -> tuple[T, bool]:
        """The resource the key names (and True), or a new one from ``make(new_id)`` (and False).

        ``find(id)``: the resource if it exists. ``durable()``: a claim kept outside Redis, which a Redis loss
        does not lose. If ``make`` raises, the claim is freed for the client's retry."""
        slot = idempotency_slot(self.kind, tenant, hashlib.sha256(key.encode()).hexdigest())
        for _ in range(3):  # again only after taking over the claim of a request that died
            claim = json.dumps({"id": new_run_id(self.kind), "request_hash": request_hash})
            if self.redis.set(slot, claim, nx=True, ex=self.ttl_s):
                try:
                    earlier = durable()
                    found = self._replay(key, request_hash, earlier, find) if earlier is not None else None
                    if found is None:
                        return make(json.loads(claim)["id"]), False
                except BaseException:
                    self._release(slot, claim.encode())
                    raise
                self.redis.set(slot, json.dumps(earlier), ex=self.ttl_s)
                return found, True
            held = self.redis.get(slot)
            if not isinstance(held, bytes):  # expired or freed meanwhile
                continue
            found = self._replay(key, request_hash, json.loads(held), find)
            if found is not None:
                return found, True
            self._release(slot, held)
        raise KeyBusyError(f"Idempotency-Key {key!r} is being claimed by other requests; retry")

    @staticmethod
    def _replay(key: str, request_hash: str, claim: Claim, find: Callable[[str], T | None]) -> T | None:
        """The resource a claim names; None when its request died before writing it (the key is free)."""
        if claim["request_hash"] != request_hash:
            raise KeyReusedError(
                f"Idempotency-Key {key!r} was already used with a different request body ({claim['id']}); "
                "use a new key for a new request"
            )
        deadline = time.monotonic() + REPLAY_WAIT_S
        while (found := find(claim["id"])) is None:  # the first request may still be writing it
            if run_age_s(claim["id"]) > CLAIM_GRACE_S:
                return None
            if time.monotonic() > deadline:
                raise KeyBusyError(f"a request with Idempotency-Key {key!r} is still creating {claim['id']}; retry")
            time.sleep(0.05)
        return found

    def _release(self, slot: str, claim: bytes) -> None:
        """Free ``slot`` if it still holds ``claim`` (another request may own it now)."""
        with self.redis.pipeline() as pipe:
            try:
                pipe.watch(slot)  # type: ignore[no-untyped-call]
                if pipe.get(slot) == claim:
                    pipe.multi()
                    pipe.delete(slot)
                    pipe.execute()
            except WatchError:  # changed meanwhile: not ours to free
                pass
