"""The RQ task that runs one closed-loop evaluation on the bc worker (queue ``bc``).

The API enqueues ``services.bc_trainer.evaluation_task.run_evaluation`` by its dotted path, so it never
imports the simulator or torch. The task reads the spec from the record, marks it running, writes progress
(trials done of all) as trials finish, and ends it succeeded with the results or failed with the error.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime
from typing import Any

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco
from dexfactory.bc.evaluation import evaluate
from dexfactory.bc.evaluation_record import EvaluationProgress, read_evaluation, update_evaluation
from dexfactory.settings import get_settings
from dexfactory.storage.base import ObjectStore

#: Seconds between progress writes to the record (the last trial always writes).
PROGRESS_EVERY_S = 2.0


def run_evaluation(evaluation_id: str, store: ObjectStore | None = None) -> dict[str, Any]:
    """Run the evaluation ``evaluation_id`` and record its outcome; returns the results (as JSON)."""
    store = store or get_settings().open_store()
    record = read_evaluation(store, evaluation_id)
    if record is None:
        raise LookupError(f"no evaluation {evaluation_id!r}")
    if record.status in {"succeeded", "failed"}:
        return record.results.model_dump(mode="json") if record.results is not None else {}
    total = record.spec.total_trials
    update_evaluation(
        store, evaluation_id, status="running", started_at=datetime.now(UTC),
        progress=EvaluationProgress(trials_total=total), error=None,
    )  # fmt: skip
    last = [0.0]

    def progress(done: int, all_trials: int) -> None:
        if done < all_trials and time.monotonic() - last[0] < PROGRESS_EVERY_S:
            return
        last[0] = time.monotonic()
        update_evaluation(store, evaluation_id, progress=EvaluationProgress(trials_done=done, trials_total=all_trials))

    try:
        results = evaluate(record.spec, store, record.tenant, evaluation_id=evaluation_id, progress=progress)
    except Exception as exc:
        update_evaluation(
            store, evaluation_id, status="failed", finished_at=datetime.now(UTC), error=f"{type(exc).__name__}: {exc}"
        )
        raise
    update_evaluation(store, evaluation_id, status="succeeded", finished_at=datetime.now(UTC), results=results)
    return results.model_dump(mode="json")
