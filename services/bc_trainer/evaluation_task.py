"""The RQ task that runs one closed-loop evaluation on the bc worker (queue ``bc``).

The API enqueues ``services.bc_trainer.evaluation_task.run_evaluation`` by its dotted path, so it never
imports the simulator or torch. The task reads the spec from the record, marks it running, writes progress
(trials done of all) as trials finish, and ends it succeeded with the results or failed with the error.

Cancelling (``POST /evaluations/{id}/cancel``) sets ``dexfactory.jobs.queue.evaluation_cancel_key``: the
task looks for it before it starts and after every trial (from ``evaluate``'s progress callback, which raises
``EvaluationCancelled`` to leave the loop between two trials), and then ends the record ``cancelled`` with
the trials done so far. A record the API has already ended ``cancelled`` stops it the same way. A worker asked
to stop (SIGTERM) leaves between two trials too, and hands the evaluation back to the queue (its record
``queued``), to be run again from its first trial (deterministic for its seed, so the results are the same).
"""

from __future__ import annotations

import logging
import time
from datetime import UTC, datetime
from typing import Any

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco
from dexfactory.bc.evaluation import evaluate
from dexfactory.bc.evaluation_record import EvaluationProgress, EvaluationRecord, read_evaluation, update_evaluation
from dexfactory.jobs.redis_keys import evaluation_cancel_key
from dexfactory.runs import ENDED
from dexfactory.settings import get_settings
from dexfactory.storage.base import ObjectStore
from redis import Redis
from redis.exceptions import RedisError

from services.worker import HandedBack, hand_back, stopping

log = logging.getLogger(__name__)

#: Seconds between progress writes to the record (the last trial always writes).
PROGRESS_EVERY_S = 2.0
#: Seconds between looks at the record for a ``cancelled`` status (the Redis flag is read after every trial).
RECORD_POLL_S = 5.0
#: States after which the task has nothing to do.


class EvaluationCancelled(Exception):  # noqa: N818 - a signal, not an error
    """Raised from the progress callback once the evaluation is cancelled: ``evaluate`` stops between trials."""


def run_evaluation(evaluation_id: str, store: ObjectStore | None = None, redis: Redis | None = None) -> dict[str, Any]:
    """Run the evaluation ``evaluation_id`` and record its outcome; returns the results (as JSON), or the
    status and trials done of an evaluation that ended without results (cancelled)."""
    store = store or get_settings().open_store()
    record = read_evaluation(store, evaluation_id)
    if record is None:
        raise LookupError(f"no evaluation {evaluation_id!r}")
    if record.status in ENDED:  # ended before this (re)try started
        results = record.results.model_dump(mode="json") if record.results is not None else None
        return _summary(results, record.status, record.progress.trials_done, record.progress.trials_total)
    own_redis = redis is None
    redis = redis if redis is not None else Redis.from_url(get_settings().redis_url)
    try:
        return _run(record, store, redis)
    finally:
        if own_redis:
            redis.close()


def _summary(results: dict[str, Any] | None, status: str, done: int = 0, total: int = 0) -> dict[str, Any]:
    if results is not None:
        return results
    return {"status": status, "trials_done": done, "trials_total": total}


def _run(record: EvaluationRecord, store: ObjectStore, redis: Redis) -> dict[str, Any]:
    evaluation_id = record.evaluation_id
    total = record.spec.total_trials
    flag = evaluation_cancel_key(evaluation_id)

    def flagged() -> bool:
        try:
            return bool(redis.exists(flag))
        except RedisError:  # Redis down: the record's status still stops it (below)
            log.warning("evaluation %s: cannot read the cancel flag", evaluation_id, exc_info=True)
            return False

    def cancelled(done: int) -> dict[str, Any]:
        update_evaluation(
            store, evaluation_id, status="cancelled", finished_at=datetime.now(UTC),
            progress=EvaluationProgress(trials_done=done, trials_total=total),
        )  # fmt: skip
        return _summary(None, "cancelled", done, total)

    if flagged():
        return cancelled(0)
    update_evaluation(
        store, evaluation_id, status="running", started_at=datetime.now(UTC),
        progress=EvaluationProgress(trials_total=total), error=None,
    )  # fmt: skip
    last = [0.0]
    looked = [time.monotonic()]
    done_so_far = [0]

    def progress(done: int, all_trials: int) -> None:
        done_so_far[0] = done
        stop = flagged()
        if not stop and time.monotonic() - looked[0] >= RECORD_POLL_S:
            looked[0] = time.monotonic()
            current = read_evaluation(store, evaluation_id)
            stop = current is not None and current.status == "cancelled"
        if stop and done < all_trials:
            raise EvaluationCancelled(f"evaluation {evaluation_id} cancelled after {done} of {all_trials} trials")
        if stopping() and done < all_trials:
            hand_back(f"evaluation {evaluation_id} stopped after {done} of {all_trials} trials: its worker is stopping")
        if done < all_trials and time.monotonic() - last[0] < PROGRESS_EVERY_S:
            return
        last[0] = time.monotonic()
        update_evaluation(store, evaluation_id, progress=EvaluationProgress(trials_done=done, trials_total=all_trials))

    try:
        results = evaluate(record.spec, store, record.tenant, evaluation_id=evaluation_id, progress=progress)
    except EvaluationCancelled:
        return cancelled(done_so_far[0])
    except HandedBack:
        update_evaluation(
            store, evaluation_id, status="queued", started_at=None, progress=EvaluationProgress(trials_total=total)
        )
        raise
    except Exception as exc:
        update_evaluation(
            store, evaluation_id, status="failed", finished_at=datetime.now(UTC), error=f"{type(exc).__name__}: {exc}"
        )
        raise
    update_evaluation(store, evaluation_id, status="succeeded", finished_at=datetime.now(UTC), results=results)
    return results.model_dump(mode="json")
