"""The BC run record: ``bc-runs/<run_id>/run.json`` in the object store.

The API writes it ``queued`` (with its tenant); the bc trainer updates it read-modify-write as training runs
(status, progress, loss curves, the checkpoint) and keeps the fields it does not own.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from dexfactory.bc.spec import BCRunSpec
from dexfactory.runs import RunKind, RunTimes, ids


class ManifestRef(BaseModel):
    """A dataset a run trained on, as it was then: its id and the SHA-256 of its manifest."""

    dataset_id: str
    manifest_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    episodes: int = Field(ge=0)
    frames: int = Field(ge=0)


class BCCheckpointRef(BaseModel):
    key: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    size: int = Field(ge=0, description="bytes")


class BCRunProgress(BaseModel):
    """Where training stands, as a job's progress says it: how far, how fast, how well, how long to go."""

    fraction: float = Field(0.0, ge=0.0, le=1.0, description="of the planned epochs (or of max_wall_s, if further)")
    epochs_done: int = Field(0, ge=0)
    epochs: int = Field(0, ge=0, description="planned")
    samples_seen: int = Field(0, ge=0)
    samples_per_s: float | None = Field(None, ge=0.0, description="training samples per second of wall time so far")
    train_loss: float | None = Field(None, description="the latest epoch's mean training loss")
    val_loss: float | None = Field(None, description="the latest epoch's validation loss")
    eta_s: float | None = Field(None, ge=0.0, description="seconds to the end at the current rate")


class BCRunView(RunTimes):
    """A BC run as its tenant sees it: its spec, where training stands, and once it has succeeded, the
    checkpoint."""

    model_config = ConfigDict(extra="forbid")

    run_id: str
    spec: BCRunSpec
    created_at: datetime
    progress: BCRunProgress = BCRunProgress()
    curves: list[dict[str, Any]] = Field(default_factory=list, description="per epoch: train and val loss")
    manifests: list[ManifestRef] = Field(
        default_factory=list, description="the datasets it trained on, with their manifests' SHA-256"
    )
    data_signature: dict[str, Any] | None = Field(
        None, description="what the mix's datasets share (hand, fps, cameras, frame size): what the policy serves"
    )
    checkpoint: BCCheckpointRef | None = None
    train_samples_per_s: float | None = None
    code_version: str | None = None
    error: str | None = None


class BCRunRecord(BCRunView):
    """The stored record: the view and its owner."""

    tenant: str


BC_RUNS = RunKind(
    prefix=ids.BC_RUN, folder="bc-runs", file="run.json", record=BCRunRecord, id_field="run_id", noun="BC run"
)
bc_run_key = BC_RUNS.key
read_bc_run = BC_RUNS.read
write_bc_run = BC_RUNS.write
update_bc_run = BC_RUNS.update


def bc_run_evaluations_prefix(run_id: str) -> str:
    """One marker per closed-loop evaluation of the run's policy: what GET /bc-runs/{id} lists."""
    return BC_RUNS.prefix_key(run_id) + "evaluations/"


def init_from_problem(earlier: BCRunRecord | None, spec: BCRunSpec, tenant: str) -> str | None:
    """Why ``spec`` cannot continue the run its ``init_from`` names, whose record is ``earlier`` (None: the
    run does not exist), for ``tenant``: missing or another tenant's, not succeeded, or trained with other
    inputs or model. None when it can (or when ``spec`` continues nothing). The API (422 on ``init_from``)
    and the trainer (``BCInitError``) both ask this, so they refuse the same runs with the same words."""
    if spec.init_from is None:
        return None
    if earlier is None or earlier.tenant != tenant or earlier.run_id != spec.init_from:
        return f"no BC run {spec.init_from!r} to continue from"
    if earlier.status != "succeeded" or earlier.checkpoint is None:
        return f"BC run {spec.init_from!r} is {earlier.status!r}: only a succeeded run can be continued"
    for part in ("inputs", "model"):
        if getattr(earlier.spec, part) != getattr(spec, part):
            return (
                f"BC run {spec.init_from!r} was trained with other {part} ({getattr(earlier.spec, part)!r}); "
                f"continuing needs the same {part}"
            )
    return None
