"""Residual-policy checkpoints in the object store, fetched and cached locally by content hash.

Keys: ``policies/<policy_id>/policy.json`` (the record: status, spec, learning curve, evaluations, the
final checkpoint's key and SHA-256) and ``policies/<policy_id>/checkpoints/<timesteps>.zip`` (SB3 PPO
archives). The shipped default checkpoint lives in the repository (``checkpoints/default``) and answers
to the id ``default`` when the store has none of that name.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexfactory.config import SkillTiming
from dexfactory.lru import LRUCache
from dexfactory.rl.spec import TrainingSpec
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore, sha256_file

REFERENCE = "reference"
DEFAULT_POLICY_ID = "default"
SHIPPED_DEFAULT = Path(__file__).resolve().parents[3] / "checkpoints" / DEFAULT_POLICY_ID


def shipped_record() -> dict[str, Any] | None:
    """The shipped default's record (``checkpoints/default/policy.json``), or None when the repository has no
    complete default. Every job's validation consults it, so it is parsed once per file version, and the
    files are looked at at most once a second. Do not modify the returned record."""
    global _shipped
    now = time.monotonic()
    if now - _shipped.checked_at > 1.0:
        record, model = SHIPPED_DEFAULT / "policy.json", SHIPPED_DEFAULT / "model.zip"
        try:
            version = (record.stat().st_mtime_ns, record.stat().st_size, model.stat().st_size)
        except FileNotFoundError:
            version = None
        parsed = _shipped.record if version == _shipped.version else None
        if version is not None and parsed is None:
            parsed = json.loads(record.read_text())
        _shipped = _Shipped(now, version, parsed)
    return _shipped.record


@dataclass(frozen=True)
class _Shipped:
    checked_at: float
    version: tuple[int, int, int] | None
    record: dict[str, Any] | None


_shipped = _Shipped(-1e9, None, None)


def default_policy_id() -> str:
    """The policy generation uses when a job names none: the shipped default checkpoint if it is in the
    repository and beat the reference skill in its recorded evaluation, else the reference skill."""
    record = shipped_record()
    if record is None:
        return REFERENCE
    best = record.get("best") or {}
    return DEFAULT_POLICY_ID if best.get("residual_success", 0) > best.get("reference_success", 1) else REFERENCE


class PolicyNotFoundError(LookupError):
    """No policy of that id (or it has not finished training)."""


def policy_record_key(policy_id: str) -> str:
    return f"policies/{policy_id}/policy.json"


def checkpoint_key(policy_id: str, timesteps: int) -> str:
    return f"policies/{policy_id}/checkpoints/{timesteps:010d}.zip"


class SB3ResidualPolicy:
    """A trained SB3 PPO model as the skill's residual hook (deterministic actions).

    :param training: the spec it was trained with, when known: generation applies its residual bounds and
        checks its hand and timing (the observation includes the phase t/T).
    """

    def __init__(self, model: Any, policy_id: str, training: TrainingSpec | None = None) -> None:
        self.model, self.policy_id, self.training = model, policy_id, training
        self.observes_shape = training is not None and training.shape_in_observation

    def residual(self, privileged_state: NDArray[np.float32]) -> NDArray[np.float32]:
        action, _ = self.model.predict(privileged_state, deterministic=True)
        return np.asarray(action, dtype=np.float32)


def policy_mismatch(record: dict[str, Any], hand: str, timing: SkillTiming) -> str | None:
    """Why a policy cannot serve a job of this hand and skill timing (None when it can)."""
    trained = _training_spec(record)
    if trained is None:
        return "its record has no valid training spec"
    if trained.scene.hand != hand:
        return f"it was trained for the {trained.scene.hand}, the job uses the {hand}"
    if trained.timing != timing:
        return (
            f"it was trained with other skill timing ({trained.timing.model_dump()}), the job has {timing.model_dump()}"
        )
    return None


#: Parsed training specs of recently checked records, by identity (each entry holds its record, so the id
#: cannot be reused while cached): every job's validation checks the same few records.
_SPECS = LRUCache[int, tuple[dict[str, Any], TrainingSpec | None]](64)


def _training_spec(record: dict[str, Any]) -> TrainingSpec | None:
    cached = _SPECS.get(id(record))
    if cached is not None and cached[0] is record:
        return cached[1]
    try:
        trained: TrainingSpec | None = TrainingSpec.model_validate(record.get("spec") or {})
    except ValueError:
        trained = None
    _SPECS.put(id(record), (record, trained))
    return trained


def _cache_dir() -> Path:
    from dexfactory.datasets.reader import cache_root

    return cache_root() / "policies"


def fetch_checkpoint(store: ObjectStore | None, policy_id: str) -> tuple[Path, dict[str, Any]]:
    """Local path of a policy's final checkpoint (downloaded once, cached by SHA-256) and its record."""
    record: dict[str, Any] | None = None
    if store is not None:
        try:
            record = store.get_json(policy_record_key(policy_id))
        except ObjectNotFoundError:
            record = None
    if record is None:
        shipped = shipped_record() if policy_id == DEFAULT_POLICY_ID else None
        if shipped is not None:
            return SHIPPED_DEFAULT / "model.zip", shipped
        raise PolicyNotFoundError(f"no policy {policy_id!r}; use 'reference' or the id of a trained policy")
    if record.get("status") != "succeeded" or not record.get("checkpoint"):
        raise PolicyNotFoundError(f"policy {policy_id!r} is {record.get('status')!r}, not ready to generate with")
    sha = record["checkpoint"]["sha256"]
    local = _cache_dir() / f"{sha}.zip"
    if not local.is_file():
        assert store is not None
        local.parent.mkdir(parents=True, exist_ok=True)
        # A private temporary name: workers on one host may fetch the same checkpoint at once.
        fd, name = tempfile.mkstemp(dir=local.parent, prefix=f".{sha[:12]}-", suffix=".part")
        os.close(fd)
        tmp = Path(name)
        try:
            store.get_file(record["checkpoint"]["key"], tmp)
            if sha256_file(tmp) != sha:
                raise PolicyNotFoundError(f"policy {policy_id!r}: checkpoint does not match its SHA-256")
            os.replace(tmp, local)
        finally:
            tmp.unlink(missing_ok=True)
    return local, record


def load_policy(store: ObjectStore | None, policy_id: str) -> SB3ResidualPolicy | None:
    """The residual policy named by a job's ``policy`` field; None for "reference" (zero residual)."""
    if policy_id == REFERENCE:
        return None
    from stable_baselines3 import PPO

    path, record = fetch_checkpoint(store, policy_id)
    spec = record.get("spec")
    return SB3ResidualPolicy(
        PPO.load(path, device="cpu"), policy_id, TrainingSpec.model_validate(spec) if spec else None
    )
