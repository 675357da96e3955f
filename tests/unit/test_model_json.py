"""model_json writes what pydantic writes, with the given fields spliced in as already serialized JSON."""

import json
from datetime import UTC, datetime

from dexfactory.datasets.spec import GenerationSpec
from dexfactory.jobs.record import JobProgress, JobRecord, JobState
from dexfactory.model_json import model_json

from services.api.models import Job


def test_a_record_and_its_view_read_back_as_pydantic_writes_them() -> None:
    spec = GenerationSpec.model_validate({"num_trajectories": 3, "seed": 7, "dataset": {"id": "mix"}})
    t = datetime(2026, 12, 13, 23, 0, 0, 123456, tzinfo=UTC)
    record = JobRecord(job_id="job-1", tenant="t", spec=spec, request_hash="h", created_at=t, updated_at=t)
    progress = JobProgress(
        shards_total=1, shards_done=0, shards_running=1, shards_failed=0, shard_tries=1, target=3,
        attempted=4, accepted=3, yield_=0.75, rate_per_s=1.0 / 3.0, eta_s=None, started_at=t,
    )  # fmt: skip
    view = Job(
        job_id="job-1", state=JobState.running, dataset_id="mix", spec=spec, progress=progress,
        idempotency_key="k", created_at=t, updated_at=t,
    )  # fmt: skip
    spec_json = spec.model_dump_json()
    for model in (record, view):
        spliced = model_json(model, spec=spec_json)
        assert json.loads(spliced) == json.loads(model.model_dump_json(by_alias=True))
        assert list(json.loads(spliced)) == list(json.loads(model.model_dump_json(by_alias=True)))  # field order
    assert JobRecord.model_validate_json(model_json(record, spec=spec_json)) == record
    assert '"yield":0.75' in model_json(view, spec=spec_json).decode()  # the alias, as the API documents it
