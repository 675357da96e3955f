"""Residual-policy checkpoints in the object store, fetched and cached locally by content hash.

Keys: ``policies/<policy_id>/policy.json`` (the record, ``dexfactory.rl.policy_record``) and
``policies/<policy_id>/checkpoints/<timesteps>.zip`` (SB3 PPO archives). The shipped default checkpoint
lives in the repository (``checkpoints/default``) and answers to the id ``default`` when the store has none
of that name.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexfactory.rl.policy_record import (
    DEFAULT_POLICY_ID,
    REFERENCE,
    SHIPPED_DEFAULT,
    PolicyRecord,
    read_policy_record,
)
from dexfactory.rl.spec import TrainingSpec
from dexfactory.storage.base import ObjectStore, sha256_file


class PolicyNotFoundError(LookupError):
    """No policy of that id (or it has not finished training)."""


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


def _cache_dir() -> Path:
    from dexfactory.datasets.reader import cache_root

    return cache_root() / "policies"


def fetch_checkpoint(store: ObjectStore | None, policy_id: str) -> tuple[Path, PolicyRecord]:
    """Local path of a policy's final checkpoint (downloaded once, cached by SHA-256) and its record."""
    record = read_policy_record(store, policy_id)
    if record is None:
        raise PolicyNotFoundError(f"no policy {policy_id!r}; use 'reference' or the id of a trained policy")
    if record.status != "succeeded" or record.checkpoint is None:
        raise PolicyNotFoundError(f"policy {policy_id!r} is {record.status!r}, not ready to generate with")
    if policy_id == DEFAULT_POLICY_ID:  # the shipped one: its file is in the repository
        return SHIPPED_DEFAULT / "model.zip", record
    sha = record.checkpoint.sha256
    local = _cache_dir() / f"{sha}.zip"
    if not local.is_file():
        assert store is not None
        local.parent.mkdir(parents=True, exist_ok=True)
        # A private temporary name: workers on one host may fetch the same checkpoint at once.
        fd, name = tempfile.mkstemp(dir=local.parent, prefix=f".{sha[:12]}-", suffix=".part")
        os.close(fd)
        tmp = Path(name)
        try:
            store.get_file(record.checkpoint.key, tmp)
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
    return SB3ResidualPolicy(PPO.load(path, device="cpu"), policy_id, record.spec)
