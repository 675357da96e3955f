"""Cancelling a closed-loop evaluation on the worker: the task (``services.bc_trainer.evaluation_task``) stops
between two trials once the cancel flag is set in Redis (DB 10, flushed) or the record says ``cancelled``,
and ends the record ``cancelled`` with the trials done; a flag set before it starts runs no trial. A stopping
worker hands it back between two trials instead, its record ``queued`` again."""

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from dexfactory.bc.evaluation_record import (
    EvaluationRecord,
    EvaluationSpec,
    read_evaluation,
    update_evaluation,
    write_evaluation,
)
from dexfactory.jobs.record import now
from dexfactory.jobs.redis_keys import evaluation_cancel_key
from dexfactory.storage import LocalStore
from redis import Redis

import services.bc_trainer.evaluation_task as task
import services.worker

REDIS_URL = "redis://127.0.0.1:6379/10"
EVALUATION = "eval-000000000001-00000001"
BOX = {"a1": 0.03, "a2": 0.03, "a3": 0.06, "eps1": 0.2, "eps2": 0.2}


@pytest.fixture
def redis_db() -> Iterator[Redis]:
    redis = Redis.from_url(REDIS_URL)
    redis.flushdb()
    yield redis
    redis.flushdb()
    redis.close()


@pytest.fixture
def store(tmp_path: Path) -> LocalStore:
    """A store holding one queued evaluation: the reference skill, one object, three trials."""
    store = LocalStore(tmp_path)
    spec = EvaluationSpec.model_validate(
        {"policy": {"kind": "reference"}, "objects": [{"name": "box", "group": "ID", "shape": BOX, "rgb": [1, 0.5, 0]}],
         "domain": "heldout", "trials_per_object": 3, "seed": 1}
    )  # fmt: skip
    write_evaluation(
        store, EvaluationRecord(evaluation_id=EVALUATION, tenant="alpha", spec=spec, status="queued", created_at=now())
    )
    return store


def after_first_trial(monkeypatch: pytest.MonkeyPatch, cancel: Any) -> list[int]:
    """Wrap ``evaluate``'s progress callback so ``cancel()`` runs once the first trial has finished; returns
    the trial counts the callback saw."""
    real = task.evaluate
    seen: list[int] = []

    def evaluate(*args: Any, progress: Any, **kwargs: Any) -> Any:
        def wrapped(done: int, total: int) -> None:
            seen.append(done)
            if done == 1:
                cancel()
            progress(done, total)

        return real(*args, progress=wrapped, **kwargs)

    monkeypatch.setattr(task, "evaluate", evaluate)
    return seen


def test_the_cancel_flag_stops_a_running_evaluation_between_trials(
    store: LocalStore, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen = after_first_trial(monkeypatch, lambda: redis_db.set(evaluation_cancel_key(EVALUATION), b"1"))
    summary = task.run_evaluation(EVALUATION, store, redis_db)
    assert seen == [1]  # no second trial ran
    record = read_evaluation(store, EVALUATION)
    assert record is not None and record.status == "cancelled" and record.finished_at is not None
    assert record.results is None and record.error is None and record.tenant == "alpha"
    assert (record.progress.trials_done, record.progress.trials_total) == (1, 3)
    assert summary == {"status": "cancelled", "trials_done": 1, "trials_total": 3}
    assert not store.exists(f"evaluations/{EVALUATION}/strips/box.png")
    # A retry of the task (RQ delivering it again) leaves the ended record as it is.
    assert task.run_evaluation(EVALUATION, store, redis_db) == summary
    assert read_evaluation(store, EVALUATION) == record


def test_a_record_cancelled_by_the_api_stops_it_too(
    store: LocalStore, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(task, "RECORD_POLL_S", 0.0)  # look at the record after every trial
    seen = after_first_trial(monkeypatch, lambda: update_evaluation(store, EVALUATION, status="cancelled"))
    task.run_evaluation(EVALUATION, store, redis_db)
    record = read_evaluation(store, EVALUATION)
    assert seen == [1] and record is not None and record.status == "cancelled"
    assert record.progress.trials_done == 1


def test_a_flag_set_before_it_starts_runs_no_trial(
    store: LocalStore, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    def never(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("a cancelled evaluation must not run")

    monkeypatch.setattr(task, "evaluate", never)
    redis_db.set(evaluation_cancel_key(EVALUATION), b"1")
    assert task.run_evaluation(EVALUATION, store, redis_db)["status"] == "cancelled"
    record = read_evaluation(store, EVALUATION)
    assert record is not None and record.status == "cancelled" and record.started_at is None


def test_a_stopping_worker_hands_it_back_between_trials(
    store: LocalStore, redis_db: Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    stopping = services.worker._stopping
    monkeypatch.setattr(stopping, "is_set", lambda: seen_first[0])  # SIGTERM arrives during the first trial
    seen_first = [False]
    seen = after_first_trial(monkeypatch, lambda: seen_first.__setitem__(0, True))
    with pytest.raises(services.worker.HandedBack, match="after 1 of 3 trials"):
        task.run_evaluation(EVALUATION, store, redis_db)
    assert seen == [1]
    record = read_evaluation(store, EVALUATION)
    assert record is not None and record.status == "queued" and record.started_at is None
    assert record.results is None and record.error is None and record.progress.trials_done == 0
