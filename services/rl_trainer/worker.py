"""The ``rl`` queue's job: train a residual policy named by the API (``POST /policies``).

The API enqueues the policy's id (``services.tasks``), so it never imports torch; the spec is the record's.
Its worker is ``python -m services.rl_trainer`` (what ``make up`` and compose.yaml run): it
renews the job's heartbeat while training runs. A worker asked to stop (SIGTERM) stops PPO at its next step,
closes the environments' subprocesses and hands the training back to the queue (its record ``queued``).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from dexfactory.rl.policy_record import read_policy_record
from dexfactory.rl.train import TrainingInterrupted, train
from dexfactory.settings import get_settings

from services.worker import hand_back, stopping


def train_policy(policy_id: str) -> dict[str, Any]:
    """Train, checkpoint and record policy ``policy_id`` (its spec is its record's); returns a summary of the
    final record."""
    from rq import get_current_job

    store = get_settings().open_store()
    queued = read_policy_record(store, policy_id)
    if queued is None:
        raise LookupError(f"policy {policy_id!r} has no record to train from")
    training = queued.spec
    job = get_current_job()

    def progress(done: int, total: int, latest: dict[str, Any]) -> None:
        if job is not None:
            job.meta["progress"] = {"timesteps": done, "total": total, **latest}
            job.save_meta()  # type: ignore[no-untyped-call]

    try:
        with tempfile.TemporaryDirectory(prefix="dexfactory-tb-") as logs:
            record = train(training, policy_id, store, progress=progress, log_dir=Path(logs), should_stop=stopping)
    except TrainingInterrupted as exc:
        hand_back(str(exc))
    summary = {"policy_id", "status", "checkpoint", "best", "validation", "train_wall_s"}
    return record.model_dump(mode="json", include=summary)
