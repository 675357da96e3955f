"""The one status vocabulary of every run (job, residual training, BC run, evaluation)."""

from __future__ import annotations

from enum import StrEnum


class RunStatus(StrEnum):
    """Where a run stands: ``queued`` → ``running`` → one of the three ends."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"

    def __repr__(self) -> str:  # messages quote a status as the API spells it: 'queued'
        return repr(self.value)


#: Still to end: counts against the tenant's limits, can be cancelled, is watched by the recovery sweep.
ACTIVE: frozenset[RunStatus] = frozenset({RunStatus.queued, RunStatus.running})
#: Ended: the record no longer changes.
ENDED: frozenset[RunStatus] = frozenset(RunStatus) - ACTIVE
