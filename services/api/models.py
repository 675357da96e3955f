"""Response models of the API (request bodies are the library's own specs: ``GenerationSpec``,
``TrainingSpec``, ``BCRunSpec``). Ids in responses are tenant-relative: a tenant never sees another tenant's names."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from dexfactory.bc.evaluation_record import EvaluationProgress, EvaluationView
from dexfactory.bc.record import BCRunView
from dexfactory.datasets.spec import DATASET_ID, GenerationSpec
from dexfactory.distributions import SkillDistribution, SuperquadricMixture
from dexfactory.jobs.record import JobProgress, JobResult
from dexfactory.objects.record import FittedObject, ObjectView
from dexfactory.rl.spec import TrainingSpec
from dexfactory.runs import RunStatus
from pydantic import BaseModel, ConfigDict, Field


class ErrorMessage(BaseModel):
    """Every error other than a validation error: what went wrong, in words."""

    detail: str


#: Documented on every operation with a JSON body.
UNREADABLE_BODY: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorMessage, "description": "the body is not readable JSON"},
    413: {"model": ErrorMessage, "description": "the body is larger than the server's max_body_bytes"},
}


class Job(BaseModel):
    job_id: str
    state: RunStatus
    dataset_id: str = Field(description="the target dataset (the spec's dataset.id)")
    spec: GenerationSpec
    progress: JobProgress
    result: JobResult | None = None
    errors: list[str] = Field(default_factory=list, description="shard failures and the reason a job failed")
    idempotency_key: str | None = None
    created_at: datetime
    updated_at: datetime


class JobList(BaseModel):
    items: list[Job]
    next_cursor: str | None = Field(None, description="pass as ?cursor= for the next page; null on the last")


class DatasetSummary(BaseModel):
    dataset_id: str
    episodes: int = Field(ge=0)
    frames: int = Field(ge=0)
    yield_: float = Field(alias="yield", ge=0.0, le=1.0)
    jobs: list[str] = Field(description="ids of the jobs that wrote the dataset, oldest first")
    created_at: datetime
    updated_at: datetime

    model_config = ConfigDict(populate_by_name=True, serialize_by_alias=True)


class DatasetList(BaseModel):
    items: list[DatasetSummary]
    next_cursor: str | None = None


class FileInfo(BaseModel):
    sha256: str
    size: int = Field(ge=0)


class DatasetManifest(BaseModel):
    """A dataset's ``manifest.json`` (LeRobot v3.0 layout beside it): counts, provenance, files."""

    model_config = ConfigDict(extra="allow")

    dataset_id: str
    kind: Literal["accepted", "rejected"]
    created_at: datetime
    updated_at: datetime
    code_version: str
    info: dict[str, int]
    counts: dict[str, int]
    policies: list[str]
    cameras: list[str]
    tasks: list[str]
    jobs: list[dict[str, Any]]
    files: dict[str, FileInfo]


class DatasetImport(BaseModel):
    """Demonstrations in the LeRobot v3.0 layout to register as one of the tenant's datasets (copied)."""

    model_config = ConfigDict(extra="forbid")

    source: str = Field(
        pattern=r"^(s3://[a-z0-9][a-z0-9.\-]{1,61}[a-z0-9](/\S*)?|local:\S+)$",
        description="s3://bucket/prefix (read with the server's S3 credentials) or local:<path> under the "
        "server's import root",
        examples=["local:teleop/orange-box", "s3://demos/teleop/orange-box"],
    )
    dataset_id: str = Field(pattern=DATASET_ID, description="the new dataset's id (409 if the tenant has it)")


class EstimateSpread(BaseModel):
    """One field's per-episode estimates, degrees."""

    count: int = Field(ge=0)
    mean: float
    std: float
    min: float
    max: float


class SkillDistributionFit(BaseModel):
    """p(z) fitted to a dataset's wrist trajectories, and the per-episode estimates behind it."""

    dataset_id: str
    skill_distribution: SkillDistribution = Field(description="ready to put in a job spec's skill_distribution")
    episodes: int = Field(ge=0, description="episodes whose approach was estimated")
    skipped: int = Field(ge=0, description="episodes whose wrist moved under 1 cm before contact")
    elevation_deg: EstimateSpread
    azimuth_deg: EstimateSpread | None = Field(description="null when every approach is (nearly) vertical")


class DatasetFile(BaseModel):
    path: str = Field(description="path inside the dataset (LeRobot v3.0 layout)")
    size: int = Field(ge=0)
    sha256: str | None = Field(None, description="null for manifest.json itself")
    url: str = Field(description="presigned GET URL, no credentials needed until expires_at")


class DatasetFiles(BaseModel):
    dataset_id: str
    expires_at: datetime
    files: list[DatasetFile]


class Policy(BaseModel):
    """A residual-policy training job and, once it has succeeded, the checkpoint jobs can generate with."""

    policy_id: str
    status: RunStatus
    spec: TrainingSpec
    created_at: datetime
    timesteps_done: int = 0
    learning_curve: list[dict[str, Any]] = Field(default_factory=list)
    evaluations: list[dict[str, Any]] = Field(default_factory=list)
    checkpoint: dict[str, Any] | None = None
    validation: dict[str, Any] | None = Field(
        None,
        description="the chosen checkpoint beside the reference skill on fresh shapes selection never saw "
        "(seed, n, residual_success, reference_success, fixed, lost); jobs' `auto` uses a shipped policy only if "
        "it won here",
    )
    error: str | None = None


class PolicyList(BaseModel):
    items: list[Policy]
    next_cursor: str | None = None


class BCRun(BCRunView):
    """A behaviour-cloning run: its spec, where training stands, and once it has succeeded, the checkpoint
    (its record, less the tenant)."""

    evaluations: list[str] = Field(
        default_factory=list, description="ids of the closed-loop evaluations of this run's policy, oldest first"
    )


class BCRunList(BaseModel):
    items: list[BCRun]
    next_cursor: str | None = Field(None, description="pass as ?cursor= for the next page; null on the last")


class Health(BaseModel):
    status: Literal["ok"] = "ok"


class Readiness(BaseModel):
    status: Literal["ready", "unavailable"]
    checks: dict[str, str] = Field(description="'ok' or what is wrong, per dependency (redis, store)")


class Evaluation(EvaluationView):
    """A closed-loop evaluation: its request, progress (trials done of all) and, once it has succeeded, the
    results in the seed's Table form (its record, less the tenant)."""

    progress: EvaluationProgress  # always in an answer, though a record may be made without it


class EvaluationList(BaseModel):
    items: list[Evaluation]
    next_cursor: str | None = Field(None, description="pass as ?cursor= for the next page; null on the last")


class ObjectList(BaseModel):
    items: list[ObjectView]
    next_cursor: str | None = Field(None, description="pass as ?cursor= for the next page; null on the last")


class ObjectDistributionFit(BaseModel):
    """p(φ) fitted to library objects: a job's (or a training's) ``object_distribution``, and each object's fit."""

    object_distribution: SuperquadricMixture
    objects: list[FittedObject]
