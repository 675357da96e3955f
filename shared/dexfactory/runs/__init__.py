"""Runs: what every long-running resource shares — generation jobs, residual trainings, BC runs and
evaluations. One status vocabulary (``status``), one id format (``ids``) and one typed record in the store
(``kind.RunKind``); each resource adds its spec, its record model and its key."""

from dexfactory.runs.ids import new_run_id, run_age_s, run_id_pattern
from dexfactory.runs.kind import RunKind, RunState, RunTimes, fail_if_active
from dexfactory.runs.status import ACTIVE, ENDED, RunStatus

__all__ = [
    "ACTIVE",
    "ENDED",
    "RunKind",
    "RunState",
    "RunStatus",
    "RunTimes",
    "fail_if_active",
    "new_run_id",
    "run_age_s",
    "run_id_pattern",
]
