"""Checkpoints are pickles: a worker unpickles one only after its SHA-256 matches the record its own service
wrote, and only from the key that record may name. Tampered bytes in the store (or in the local cache), a
record pointing at another object, a damaged shipped default: each is refused before anything is loaded."""

import hashlib
import io
import shutil
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
import torch
from dexfactory.bc import policy as bc_policy
from dexfactory.bc.record import bc_run_key
from dexfactory.rl import checkpoints
from dexfactory.rl.checkpoints import CheckpointIntegrityError, checkpoint_key, fetch_checkpoint, load_policy
from dexfactory.rl.policy_record import SHIPPED_POLICIES, policy_record_key, shipped_record
from dexfactory.storage import LocalStore

POLICY = "pol-0123456789ab-01234567"
RUN = "bc-0123456789ab-01234567"


@pytest.fixture
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> LocalStore:
    monkeypatch.setattr(checkpoints, "_cache_dir", lambda: tmp_path / "cache")
    return LocalStore(tmp_path / "store")


@pytest.fixture
def unpickled(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Every PPO.load and torch.load call: what a refused checkpoint must never reach."""
    from stable_baselines3 import PPO

    calls: list[Any] = []
    ppo_load, torch_load = PPO.load, torch.load

    def spy_ppo(path: Any, *args: Any, **kwargs: Any) -> Any:
        calls.append(("PPO.load", path))
        return ppo_load(path, *args, **kwargs)

    def spy_torch(f: Any, *args: Any, **kwargs: Any) -> Any:
        calls.append(("torch.load", f))
        return torch_load(f, *args, **kwargs)

    monkeypatch.setattr(PPO, "load", spy_ppo)
    monkeypatch.setattr(torch, "load", spy_torch)
    return calls


def trained_policy(store: LocalStore, tenant: str = "alpha") -> bytes:
    """The shipped default's archive stored as a tenant's trained policy, with the record the rl trainer
    writes (the key it saves under and the SHA-256 of what it saved)."""
    shipped = shipped_record()
    assert shipped is not None and shipped.checkpoint is not None
    data = (SHIPPED_POLICIES["default"] / "model.zip").read_bytes()
    key = checkpoint_key(POLICY, 240_000)
    store.put_bytes(key, data)
    record = shipped.model_copy(
        update={
            "policy_id": POLICY,
            "tenant": tenant,
            "checkpoint": shipped.checkpoint.model_copy(
                update={"key": key, "sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
            ),
        }
    )
    store.put_json(policy_record_key(POLICY), record.model_dump(mode="json"))
    return data


def tamper(data: bytes) -> bytes:
    middle = len(data) // 2
    return data[:middle] + bytes([data[middle] ^ 0xFF]) + data[middle + 1 :]


def test_a_verified_checkpoint_loads(store: LocalStore, unpickled: list[Any]) -> None:
    trained_policy(store)
    policy = load_policy(store, POLICY)
    assert policy is not None and policy.policy_id == POLICY
    assert unpickled[0][0] == "PPO.load"  # (then SB3's own torch.load of the archive's members)
    assert isinstance(unpickled[0][1], io.BytesIO)  # the bytes that were hashed, not a file read again


def test_tampered_bytes_in_the_store_are_refused_unloaded(store: LocalStore, unpickled: list[Any]) -> None:
    data = trained_policy(store)
    store.put_bytes(checkpoint_key(POLICY, 240_000), tamper(data))
    with pytest.raises(CheckpointIntegrityError, match=r"SHA-256 .* is not its record's.*not loaded"):
        load_policy(store, POLICY)
    assert unpickled == []
    assert not list((store.root.parent / "cache").glob("*.zip"))  # nothing cached either


def test_a_tampered_cache_entry_is_fetched_again(store: LocalStore, unpickled: list[Any]) -> None:
    data = trained_policy(store)
    path, _ = fetch_checkpoint(store, POLICY)
    path.write_bytes(tamper(data))  # someone changed the cached file
    assert load_policy(store, POLICY) is not None  # fetched again from the store, verified, loaded
    assert path.read_bytes() == data
    path.write_bytes(tamper(data))
    store.put_bytes(checkpoint_key(POLICY, 240_000), tamper(data))  # and the store's too
    with pytest.raises(CheckpointIntegrityError):
        load_policy(store, POLICY)
    assert [name for name, _ in unpickled].count("PPO.load") == 1


@pytest.mark.parametrize(
    "key",
    [
        "policies/pol-aaaaaaaaaaaa-aaaaaaaa/checkpoints/0000240000.zip",  # another policy's checkpoint
        "datasets/beta/grasps/meta/info.json",  # any other object
        f"policies/{POLICY}/checkpoints/../../pol-aaaaaaaaaaaa-aaaaaaaa/checkpoints/0000240000.zip",
        f"policies/{POLICY}/policy.json",
    ],
)
def test_a_record_cannot_point_at_another_object(store: LocalStore, unpickled: list[Any], key: str) -> None:
    data = trained_policy(store)
    if ".." not in key and not key.endswith("policy.json"):
        store.put_bytes(key, data)  # the very bytes the record's SHA-256 names: only the key is wrong
    record = store.get_json(policy_record_key(POLICY))
    record["checkpoint"]["key"] = key
    store.put_json(policy_record_key(POLICY), record)
    with pytest.raises(CheckpointIntegrityError, match="outside the policy"):
        load_policy(store, POLICY)
    assert unpickled == []


def test_a_damaged_shipped_default_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, unpickled: list[Any]
) -> None:
    damaged = tmp_path / "default"
    shutil.copytree(SHIPPED_POLICIES["default"], damaged)
    (damaged / "model.zip").write_bytes(tamper((damaged / "model.zip").read_bytes()))
    monkeypatch.setitem(SHIPPED_POLICIES, "default", damaged)
    with pytest.raises(CheckpointIntegrityError, match="'default'"):
        load_policy(None, "default")
    assert unpickled == []


# ---------------------------------------------------------------------------------------------------- BC
def bc_run(store: LocalStore, tenant: str = "alpha") -> bytes:
    """A succeeded BC run's record and a weights-only checkpoint, as ``train_bc`` writes them."""
    buffer = io.BytesIO()
    torch.save({"format": bc_policy.CHECKPOINT_FORMAT, "state_dict": {"w": torch.zeros(2)}}, buffer)
    blob = buffer.getvalue()
    key = bc_policy.checkpoint_key(RUN)
    store.put_bytes(key, blob)
    store.put_json(
        bc_run_key(RUN),
        {
            "run_id": RUN, "tenant": tenant, "status": "succeeded", "spec": {"datasets": [{"id": "grasps"}]},
            "created_at": datetime.now(UTC).isoformat(),
            "checkpoint": {"key": key, "sha256": hashlib.sha256(blob).hexdigest(), "size": len(blob)},
        },
    )  # fmt: skip
    return blob


def test_a_bc_checkpoint_is_read_only_once_verified(store: LocalStore, unpickled: list[Any]) -> None:
    blob = bc_run(store)
    _, payload = bc_policy.read_checkpoint(store, RUN, "alpha")
    assert payload["format"] == bc_policy.CHECKPOINT_FORMAT and len(unpickled) == 1
    with pytest.raises(bc_policy.BCPolicyError, match="no BC run"):  # another tenant's: not even read
        bc_policy.read_checkpoint(store, RUN, "beta")
    store.put_bytes(bc_policy.checkpoint_key(RUN), tamper(blob))
    with pytest.raises(bc_policy.BCPolicyError, match=r"SHA-256 .* is not the record's.*not loaded"):
        bc_policy.read_checkpoint(store, RUN, "alpha")
    assert len(unpickled) == 1


def test_a_bc_record_cannot_point_at_another_object(store: LocalStore, unpickled: list[Any]) -> None:
    blob = bc_run(store)
    store.put_bytes("bc-runs/bc-aaaaaaaaaaaa-aaaaaaaa/policy.pt", blob)
    record = store.get_json(bc_run_key(RUN))
    record["checkpoint"]["key"] = "bc-runs/bc-aaaaaaaaaaaa-aaaaaaaa/policy.pt"  # same bytes, another run's key
    store.put_json(bc_run_key(RUN), record)
    with pytest.raises(bc_policy.BCPolicyError, match="outside the run"):
        bc_policy.read_checkpoint(store, RUN, "alpha")
    assert unpickled == []
