"""The one run concept: statuses, ids and records every kind of run shares."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import pytest
from dexfactory.bc.evaluation_record import EVALUATIONS
from dexfactory.bc.record import BC_RUNS
from dexfactory.jobs.record import JOBS
from dexfactory.rl.policy_record import POLICIES
from dexfactory.runs import (
    ACTIVE,
    ENDED,
    RunKind,
    RunStatus,
    fail_if_active,
    ids,
    new_run_id,
    run_age_s,
    run_id_pattern,
)
from dexfactory.storage import LocalStore
from dexfactory.storage.base import ObjectNotFoundError

KINDS = (JOBS, POLICIES, BC_RUNS, EVALUATIONS)
CONSOLE_JS = Path(__file__).resolve().parents[2] / "services" / "api" / "console" / "console.js"


def test_every_status_is_active_or_ended_and_quotes_as_the_api_spells_it() -> None:
    assert set(RunStatus) == ACTIVE | ENDED and not ACTIVE & ENDED
    assert {"queued", "running"} == ACTIVE
    assert f"{RunStatus.queued!r}" == "'queued'" and json.dumps(RunStatus.failed) == '"failed"'


def test_the_console_knows_the_same_active_statuses() -> None:
    found = re.search(r"const ACTIVE = new Set\(\[([^\]]*)\]\)", CONSOLE_JS.read_text())
    assert found is not None, "console.js no longer declares ACTIVE"
    assert set(json.loads(f"[{found.group(1)}]")) == set(ACTIVE)


def test_ids_carry_their_kind_and_age_and_sort_by_creation() -> None:
    first = new_run_id(ids.BC_RUN)
    time.sleep(0.002)
    second = new_run_id(ids.BC_RUN)
    assert (
        first < second and re.match(run_id_pattern(ids.BC_RUN), first) and not re.match(run_id_pattern(ids.JOB), first)
    )
    assert 0 <= run_age_s(first) < 5
    assert {kind.prefix for kind in KINDS} == {ids.JOB, ids.POLICY, ids.BC_RUN, ids.EVALUATION}
    for kind in KINDS:
        made = kind.new_id()
        assert re.match(kind.id_pattern, made)
        assert not any(re.match(other.id_pattern, made) for other in KINDS if other is not kind)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.folder)
def test_a_record_id_that_cannot_name_a_record_is_not_found(tmp_path: Path, kind: RunKind[Any]) -> None:
    store = LocalStore(tmp_path)
    for bad in ("../x", "a/b", "..", ""):
        assert kind.read(store, bad) is None


def test_a_lost_run_is_failed_once_keeping_what_its_kind_stores(tmp_path: Path) -> None:
    store = LocalStore(tmp_path)
    key = BC_RUNS.key("bc-x")
    store.put_json(key, {"run_id": "bc-x", "status": "running", "tenant": "alpha", "curves": [{"epoch": 1}]})
    assert fail_if_active(store, key, "its worker was lost")
    stored = store.get_json(key)
    assert stored["status"] == "failed" and stored["error"] == "its worker was lost" and stored["finished_at"]
    assert stored["tenant"] == "alpha" and stored["curves"] == [{"epoch": 1}]
    assert not fail_if_active(store, key, "again")  # ended: left alone
    assert store.get_json(key)["error"] == "its worker was lost"
    assert not fail_if_active(store, BC_RUNS.key("bc-missing"), "nothing there")


def test_upsert_makes_the_record_a_local_training_names(tmp_path: Path) -> None:
    from dexfactory.rl.spec import TrainingSpec

    store = LocalStore(tmp_path)
    record = POLICIES.upsert(store, "residual", status="queued", spec=TrainingSpec().model_dump(mode="json"))
    assert record.policy_id == "residual" and POLICIES.read(store, "residual") == record
    with pytest.raises(ObjectNotFoundError):
        BC_RUNS.update(store, "bc-none", status="running")  # update never makes a record
