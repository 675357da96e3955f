"""The policy record: what a residual policy is, ``policies/<policy_id>/policy.json`` in the object store.

The API writes it ``queued`` (with its tenant); the rl trainer updates it as training runs (status, learning
curve, evaluations, the best checkpoint). The shipped residuals live in the repository, one per hand
(``SHIPPED_POLICIES``): ``checkpoints/default`` (the five-finger Shadow Hand) answers to the id ``default``,
``checkpoints/default-lite`` (the four-finger Lite) to ``default-lite``; a job that asks for ``auto`` gets
the one for its hand. A service resolves a tenant's policy with ``tenant_policy``: the tenant's own,
or the shipped default; a record without an owner is nobody's there (it is what the local, tenant-less
commands train).
"""

from __future__ import annotations

import json
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from dexfactory.distributions import LibraryObjects
from dexfactory.rl.spec import TrainingSpec
from dexfactory.runs import RunKind, RunTimes, ids
from dexfactory.skill.timing import SkillTiming
from dexfactory.skill.version import REFERENCE_SKILL_VERSION
from dexfactory.storage.base import ObjectStore

REFERENCE = "reference"
DEFAULT_POLICY_ID = "default"
#: The shipped residual trained for the realistic objects of ``dexfactory.objects.shapes`` (when shipped).
OBJECTS_POLICY_ID = "objects"
_CHECKPOINTS = Path(__file__).resolve().parents[3] / "checkpoints"
#: The shipped residual policies: id → folder (model.zip, policy.json, learning_curve.png): one per hand, and
#: one for the realistic objects.
SHIPPED_POLICIES: dict[str, Path] = {
    DEFAULT_POLICY_ID: _CHECKPOINTS / DEFAULT_POLICY_ID,
    "default-lite": _CHECKPOINTS / "default-lite",
    OBJECTS_POLICY_ID: _CHECKPOINTS / OBJECTS_POLICY_ID,
}


class CheckpointRef(BaseModel):
    """One SB3 checkpoint in the store."""

    key: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    timesteps: int | None = Field(None, ge=0)
    size: int | None = Field(None, ge=0, description="bytes")


class PolicyRecord(RunTimes):
    """A residual-policy training run and, once it has succeeded, the checkpoint jobs generate with."""

    model_config = ConfigDict(extra="forbid")

    policy_id: str
    tenant: str | None = Field(None, description="the owner; None only for the shipped default")
    spec: TrainingSpec
    created_at: datetime | None = None
    timesteps_done: int = Field(0, ge=0)
    learning_curve: list[dict[str, Any]] = Field(default_factory=list)
    evaluations: list[dict[str, Any]] = Field(default_factory=list)
    best: dict[str, Any] | None = Field(None, description="the best evaluation so far, with its checkpoint")
    checkpoint: CheckpointRef | None = Field(None, description="what generation uses: the best checkpoint")
    validation: dict[str, Any] | None = Field(
        None, description="the chosen checkpoint and the reference on fresh shapes selection never saw"
    )
    train_wall_s: float | None = Field(None, ge=0)
    code_version: str | None = None
    reference_skill_version: int | None = Field(
        None, ge=1, description="the reference skill's version it was trained over (None: not yet, or 1)"
    )
    note: str | None = Field(None, description="set when a checkpoint is exported before training ended")

    def not_trained(self) -> str | None:
        """Why this policy has no checkpoint to act with (None once it has)."""
        if self.status == "succeeded" and self.checkpoint is not None:
            return None
        return f"it is {self.status!r}, not trained yet"

    def mismatch(self, hand: str, timing: SkillTiming) -> str | None:
        """Why this policy cannot serve a job of this hand and skill timing (None when it can)."""
        if (trained_over := self.reference_skill_version or 1) != REFERENCE_SKILL_VERSION:
            return (
                f"it was trained over version {trained_over} of the reference skill, and this build's is "
                f"version {REFERENCE_SKILL_VERSION}: train it again"
            )
        trained = self.spec
        if trained.scene.hand != hand:
            return f"it was trained for the {trained.scene.hand}, the job uses the {hand}"
        if trained.timing != timing:
            return (
                f"it was trained with other skill timing ({trained.timing.model_dump()}), "
                f"the job has {timing.model_dump()}"
            )
        return None

    def beats_reference(self) -> bool:
        """Whether the residual did better than the reference skill: on the validation shapes where it was
        validated, since the selection's figure is the best of many tries on the same shapes; else that."""
        measured = self.validation or self.best or {}
        return bool(measured.get("residual_success", 0) > measured.get("reference_success", 1))


POLICIES = RunKind(
    prefix=ids.POLICY,
    folder="policies",
    file="policy.json",
    record=PolicyRecord,
    id_field="policy_id",
    noun="policy training",
)
policy_record_key = POLICIES.key
write_policy_record = POLICIES.write
#: Read-modify-write of a policy's record (created from its fields when there is none: the local commands'
#: trainings), so fields another writer owns, such as the API's ``tenant``, survive.
update_policy_record = POLICIES.upsert


def read_policy_record(store: ObjectStore | None, policy_id: str) -> PolicyRecord | None:
    """A policy's record: a shipped id's is the repository's, any other id the store's; None when there is
    none."""
    if policy_id in SHIPPED_POLICIES:
        return shipped_record(policy_id)
    return None if store is None else POLICIES.read(store, policy_id)


def tenant_policy(store: ObjectStore | None, policy_id: str, tenant: str) -> PolicyRecord | None:
    """The policy ``policy_id`` as ``tenant`` may use it: a shipped one (everyone's) or a record the tenant
    owns; None otherwise — missing, another tenant's, or a record without an owner alike, so the answer says
    nothing of which."""
    record = read_policy_record(store, policy_id)
    if record is None:
        return None
    return record if policy_id in SHIPPED_POLICIES or record.tenant == tenant else None


def shipped_record(policy_id: str = DEFAULT_POLICY_ID) -> PolicyRecord | None:
    """A shipped policy's record, or None when the repository has no complete copy of it. Parsed once per
    file version; the files are looked at at most once a second."""
    folder = SHIPPED_POLICIES[policy_id]
    now = time.monotonic()
    checked, version, parsed = _shipped.get(policy_id, (-1e9, None, None))
    if now - checked > 1.0:
        record, model = folder / "policy.json", folder / "model.zip"
        try:
            current = (record.stat().st_mtime_ns, record.stat().st_size, model.stat().st_size)
        except FileNotFoundError:
            current = None
        if current != version:
            parsed = None if current is None else PolicyRecord.model_validate(json.loads(record.read_text()))
        _shipped[policy_id] = (now, current, parsed)
    return parsed


_shipped: dict[str, tuple[float, tuple[int, int, int] | None, PolicyRecord | None]] = {}


def default_policy_for(hand: str, timing: SkillTiming) -> str:
    """The policy a job that asks for ``auto`` gets: the shipped residual for this hand, when it serves the
    job's skill timing and beat the reference skill in its recorded evaluation; else the reference skill."""
    for policy_id in SHIPPED_POLICIES:
        shipped = shipped_record(policy_id)
        if shipped is None or isinstance(shipped.spec.object_distribution, LibraryObjects):
            continue  # one trained for particular objects is named, never chosen for any job
        if shipped.beats_reference() and shipped.mismatch(hand, timing) is None:
            return policy_id
    return REFERENCE
