"""Residual-policy checkpoints in the object store, fetched and cached locally by content hash.

Keys: ``policies/<policy_id>/policy.json`` (the record, ``dexfactory.rl.policy_record``) and
``policies/<policy_id>/checkpoints/<timesteps>.zip`` (SB3 PPO archives). The shipped checkpoints live in the
repository (``policy_record.SHIPPED_POLICIES``: ``default`` for the Shadow Hand, ``default-lite`` for the Lite).

An SB3 archive is a pickle: loading one runs code. So a checkpoint is unpickled only from bytes whose SHA-256
is the one the policy's record gives (the record the rl trainer wrote when it saved the file; the shipped
ones' own ``policy.json``), read from the key that record names under ``policies/<policy_id>/checkpoints/``
— never from another key, and never from a cached file without hashing it again.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dexfactory.rl.policy_record import (
    REFERENCE,
    SHIPPED_POLICIES,
    PolicyRecord,
    read_policy_record,
)
from dexfactory.rl.spec import TrainingSpec
from dexfactory.storage.base import ObjectStore, sha256_file


class PolicyNotFoundError(LookupError):
    """No policy of that id (or it has not finished training)."""


class CheckpointIntegrityError(PolicyNotFoundError):
    """A checkpoint that is not what its record names (other bytes, or a key outside its policy's folder): it
    is not unpickled."""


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


def _checked_key(policy_id: str, key: str) -> str:
    """A checkpoint key from a policy's record, once it is one the trainer writes for this policy."""
    if not re.fullmatch(rf"policies/{re.escape(policy_id)}/checkpoints/[0-9]{{10}}\.zip", key):
        raise CheckpointIntegrityError(
            f"policy {policy_id!r}: its record names a checkpoint outside the policy ({key!r})"
        )
    return key


def _mismatch(policy_id: str, digest: str, expected: str) -> CheckpointIntegrityError:
    return CheckpointIntegrityError(
        f"policy {policy_id!r}: the checkpoint's SHA-256 ({digest[:12]}…) is not its record's ({expected[:12]}…); "
        "it was replaced or damaged, and is not loaded"
    )


def fetch_checkpoint(store: ObjectStore | None, policy_id: str) -> tuple[Path, PolicyRecord]:
    """Local path of a policy's final checkpoint (downloaded once, cached by SHA-256, checked against the
    record) and its record. ``CheckpointIntegrityError`` when the bytes are not the record's."""
    record = read_policy_record(store, policy_id)
    if record is None:
        raise PolicyNotFoundError(f"no policy {policy_id!r}; use 'reference' or the id of a trained policy")
    if problem := record.not_trained():
        raise PolicyNotFoundError(f"policy {policy_id!r} cannot act: {problem}")
    assert record.checkpoint is not None  # not_trained says so
    sha = record.checkpoint.sha256
    if policy_id in SHIPPED_POLICIES:  # a shipped one: its file is in the repository, its hash in policy.json
        local = SHIPPED_POLICIES[policy_id] / "model.zip"
        if (digest := sha256_file(local)) != sha:
            raise _mismatch(policy_id, digest, sha)
        return local, record
    key = _checked_key(policy_id, record.checkpoint.key)
    local = _cache_dir() / f"{sha}.zip"
    if local.is_file() and sha256_file(local) != sha:  # a damaged cache entry: fetch it again
        local.unlink(missing_ok=True)
    if not local.is_file():
        assert store is not None
        local.parent.mkdir(parents=True, exist_ok=True)
        # A private temporary name: workers on one host may fetch the same checkpoint at once.
        fd, name = tempfile.mkstemp(dir=local.parent, prefix=f".{sha[:12]}-", suffix=".part")
        os.close(fd)
        tmp = Path(name)
        try:
            store.get_file(key, tmp)
            if (digest := sha256_file(tmp)) != sha:
                raise _mismatch(policy_id, digest, sha)
            os.replace(tmp, local)
        finally:
            tmp.unlink(missing_ok=True)
    return local, record


def verified_checkpoint(store: ObjectStore | None, policy_id: str) -> tuple[bytes, PolicyRecord]:
    """The checkpoint's bytes, hashed once more after reading (what is unpickled is what was checked), and
    its record."""
    path, record = fetch_checkpoint(store, policy_id)
    assert record.checkpoint is not None
    return _checked_bytes(policy_id, path.read_bytes(), record.checkpoint.sha256), record


def stored_checkpoint_bytes(store: ObjectStore, policy_id: str, checkpoint: Mapping[str, Any]) -> bytes:
    """The bytes of one of a policy's checkpoints (a record's ``{key, sha256, ...}``, such as an evaluation's),
    read from the store and checked against the recorded SHA-256 before anyone unpickles them."""
    data = store.get_bytes(_checked_key(policy_id, str(checkpoint["key"])))
    return _checked_bytes(policy_id, data, str(checkpoint["sha256"]))


def _checked_bytes(policy_id: str, data: bytes, sha256: str) -> bytes:
    """``data``, once its SHA-256 is the recorded one."""
    if (digest := hashlib.sha256(data).hexdigest()) != sha256:
        raise _mismatch(policy_id, digest, sha256)
    return data


def load_policy(store: ObjectStore | None, policy_id: str) -> SB3ResidualPolicy | None:
    """The residual policy named by a job's ``policy`` field; None for "reference" (zero residual)."""
    if policy_id == REFERENCE:
        return None
    from stable_baselines3 import PPO

    data, record = verified_checkpoint(store, policy_id)
    return SB3ResidualPolicy(PPO.load(io.BytesIO(data), device="cpu"), policy_id, record.spec)
