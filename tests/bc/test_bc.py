"""The BC trainer: a tiny run end to end, the mixing sampler, fine-tuning, reproducibility, and a policy that
never reads the privileged state."""

import dataclasses
import hashlib
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from dexfactory.bc.data import build_data, check_shared_sizes, chunk_targets, open_store_dataset, split_episodes
from dexfactory.bc.policy import BCPolicyError, load_bc_policy
from dexfactory.bc.record import read_bc_run
from dexfactory.bc.spec import DatasetMix, VisionBCModel
from dexfactory.bc.train import BCInitError, BCRunInterrupted, train_bc
from dexfactory.config import RandomizationConfig, RenderConfig, SimConfig
from dexfactory.datasets import GraspDataset, layout
from dexfactory.generation.hand_schema import episode_schema
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.sim.grasp_task import GraspObservation, GraspTask
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.hand_info import HandVariant
from dexfactory.skill.params import SkillParams
from dexfactory.storage import LocalStore

from tests.bc.conftest import TENANT, run_id, small_spec


def observation(size: int = 48) -> GraspObservation:
    """A real observation from the grasp task, rendered at another size than the policy's images."""
    config = SimConfig(randomization=RandomizationConfig.off(), render=RenderConfig(width=size, height=size))
    task = GraspTask(GraspSimulation(config), renderer=FrameRenderer(size, size))
    task.reset(ShapeParams(0.03, 0.03, 0.06, 0.2, 0.2), SkillParams(elevation_deg=90.0, azimuth_deg=0.0), 0)
    return task.observe()


class NoPrivileged:
    """An observation whose privileged state raises when read."""

    def __init__(self, observation: GraspObservation) -> None:
        self._o = observation
        self.proprioception, self.contacts, self.frames = (
            observation.proprioception,
            observation.contacts,
            observation.frames,
        )
        self.wrist_rotation, self.wrist_position_m = observation.wrist_rotation, observation.wrist_position_m

    @property
    def privileged(self) -> Any:
        raise AssertionError("a BC policy read the privileged state")


def test_a_tiny_run_writes_a_checkpoint_a_policy_loads_and_acts_with(store: LocalStore) -> None:
    spec = small_spec(
        datasets=[DatasetMix(id="sim"), DatasetMix(id="real")], optimisation={"batch_size": 16, "epochs": 2}
    )
    record = train_bc(spec, run_id(1), store, TENANT, log_dir=None)
    p = record.progress
    assert record.status == "succeeded" and p.epochs_done == p.epochs == 2 and p.fraction == 1.0 and p.eta_s == 0
    assert p.samples_per_s and p.samples_per_s > 0 and p.train_loss == record.curves[-1]["train_loss"]
    assert [p["epoch"] for p in record.curves] == [1, 2] and all(p["val_loss"] is not None for p in record.curves)
    assert record.train_samples_per_s and record.train_samples_per_s > 0 and p.samples_seen > 0
    assert record.checkpoint is not None and store.size(record.checkpoint.key) == record.checkpoint.size
    assert store.exists(f"bc-runs/{record.run_id}/loss_curve.png")
    assert any("tfevents" in k for k in store.list(f"bc-runs/{record.run_id}/tensorboard/"))
    for ref, dataset_id in zip(record.manifests, ("sim", "real"), strict=True):
        key = layout.dataset_prefix(layout.tenant_dataset_id(TENANT, dataset_id)) + layout.MANIFEST_PATH
        assert ref.dataset_id == f"{TENANT}/{dataset_id}"
        assert ref.manifest_sha256 == hashlib.sha256(store.get_bytes(key)).hexdigest() and ref.frames > ref.episodes
    assert read_bc_run(store, record.run_id) == record

    policy = load_bc_policy(store, record.run_id, TENANT)
    obs = observation()
    action = policy.act(obs)
    assert action.dtype == np.float32 and action.shape == (24,) and np.isfinite(action).all()
    policy.reset()
    # Never the privileged state: NaN there changes nothing; reading it at all raises.
    nan = dataclasses.replace(obs, privileged=np.full_like(obs.privileged, np.nan))
    np.testing.assert_array_equal(policy.act(nan), action)
    np.testing.assert_array_equal(policy.act(cast(GraspObservation, NoPrivileged(obs))), action)

    with pytest.raises(BCPolicyError, match="no BC run"):
        load_bc_policy(store, record.run_id, "beta")
    store.put_bytes(record.checkpoint.key, store.get_bytes(record.checkpoint.key) + b"x")
    with pytest.raises(BCPolicyError, match="SHA-256"):
        load_bc_policy(store, record.run_id, TENANT)


def test_mixing_weights_set_each_datasets_share_whatever_its_size(store: LocalStore) -> None:
    spec = small_spec(datasets=[DatasetMix(id="sim", weight=1.0), DatasetMix(id="real", weight=3.0)])
    opened = [open_store_dataset(store, f"{TENANT}/{m.id}")[0] for m in spec.datasets]
    data, _ = build_data([(ds, m.weight) for ds, m in zip(opened, spec.datasets, strict=True)], spec)
    assert len(data.train[0]) > len(data.train[1])  # sim has twice the episodes, yet gets a quarter of samples
    rng = np.random.default_rng(0)
    origins = np.concatenate([data.sample(rng, 32).origin for _ in range(300)])
    assert abs((origins == 1).mean() - 0.75) < 0.02
    batch = data.sample(rng, 32)
    assert batch.images is not None and batch.images.shape == (32, 3, 28, 28)
    assert float(batch.images.min()) >= 0.0 and float(batch.images.max()) <= 1.0
    assert batch.actions.shape == (32, 2, 24)


def test_chunks_repeat_the_last_action_and_validation_holds_out_whole_episodes() -> None:
    episodes = np.array([0, 0, 0, 1, 1], dtype=np.int64)
    np.testing.assert_array_equal(chunk_targets(episodes, 3), [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 4], [4, 4, 4]])
    train, val = split_episodes(np.arange(10), 0.2, np.random.default_rng(0))
    assert len(val) == 2 and len(train) == 8 and not set(train) & set(val)
    assert len(split_episodes(np.arange(2), 0.1, np.random.default_rng(0))[1]) == 1  # at least one held out ...
    assert len(split_episodes(np.arange(1), 0.5, np.random.default_rng(0))[1]) == 0  # ... never all


def test_init_from_starts_from_the_earlier_weights_and_refuses_another_model(
    store: LocalStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    first = train_bc(small_spec(), run_id(1), store, TENANT)
    assert first.checkpoint is not None
    earlier = torch.load(store.path(first.checkpoint.key), weights_only=True)["state_dict"]

    import dexfactory.bc.train as train_module

    built: list[torch.nn.Module] = []
    real_build = train_module.build_net

    def build_and_keep(*args: Any) -> torch.nn.Module:
        built.append(real_build(*args))
        return built[-1]

    monkeypatch.setattr(train_module, "build_net", build_and_keep)
    seen: list[bool] = []

    def first_step_weights_equal() -> bool:
        if not seen:
            now = built[0].state_dict()
            seen.append(all(torch.equal(now[k], v) for k, v in earlier.items()))
        return False

    second = train_bc(
        small_spec(init_from=first.run_id), run_id(2), store, TENANT, should_stop=first_step_weights_equal
    )
    assert seen == [True] and second.status == "succeeded"

    other = small_spec(init_from=first.run_id, model=VisionBCModel(encoder_channels=(8,), keypoints=8, hidden=(32,)))
    with pytest.raises(BCInitError, match="other model"):
        train_bc(other, run_id(3), store, TENANT)
    failed = read_bc_run(store, run_id(3))
    assert failed is not None and failed.status == "failed" and "other model" in (failed.error or "")
    with pytest.raises(BCInitError, match="no BC run"):
        train_bc(small_spec(init_from=first.run_id), run_id(4), LocalStore(store.root), "beta")


def test_a_fixed_seed_gives_the_same_first_epoch_loss(store: LocalStore) -> None:
    losses = [
        train_bc(small_spec(seed=s), run_id(10 + i), store, TENANT).curves[0]["train_loss"]
        for i, s in enumerate((3, 3, 4))
    ]
    assert losses[0] == losses[1] != losses[2]


def test_should_stop_ends_the_run_cancelled_without_a_checkpoint(store: LocalStore) -> None:
    calls = iter(range(1000))
    record = train_bc(
        small_spec(optimisation={"epochs": 3}), run_id(20), store, TENANT, should_stop=lambda: next(calls) >= 3
    )
    assert record.status == "cancelled" and record.checkpoint is None and record.finished_at is not None
    assert not store.exists(f"bc-runs/{record.run_id}/policy.pt")


def test_a_stopping_worker_queues_the_run_again_for_another_try(store: LocalStore) -> None:
    calls = iter(range(1000))
    with pytest.raises(BCRunInterrupted, match="its worker is stopping"):
        train_bc(small_spec(), run_id(21), store, TENANT, should_interrupt=lambda: next(calls) >= 2)
    record = read_bc_run(store, run_id(21))
    assert record is not None and record.status == "queued" and record.started_at is None
    assert record.checkpoint is None and record.finished_at is None and record.error is None
    assert train_bc(small_spec(), run_id(21), store, TENANT).status == "succeeded"  # the next try runs it whole


def test_a_missing_dataset_fails_the_run_with_a_clear_error(tmp_path: Path) -> None:
    store = LocalStore(tmp_path)
    with pytest.raises(ValueError, match="does not exist"):
        train_bc(small_spec(), run_id(30), store, TENANT)
    record = read_bc_run(store, run_id(30))
    assert record is not None and record.status == "failed" and "alpha/sim" in (record.error or "")


def test_a_budget_spent_before_the_first_step_fails_the_run(store: LocalStore) -> None:
    with pytest.raises(ValueError, match="ended before the first training step"):
        train_bc(small_spec(max_wall_s=1e-3), run_id(40), store, TENANT)
    record = read_bc_run(store, run_id(40))
    assert record is not None and record.status == "failed" and record.checkpoint is None


def test_a_mix_of_hands_is_refused_and_the_signature_recorded(store: LocalStore) -> None:
    record = train_bc(small_spec(), run_id(41), store, TENANT)
    assert record.data_signature is not None and record.data_signature["hand"] == "shadow_hand"
    assert load_bc_policy(store, run_id(41), TENANT).data_signature == record.data_signature
    manifest_key = layout.dataset_prefix(layout.tenant_dataset_id(TENANT, "real")) + layout.MANIFEST_PATH
    manifest = store.get_json(manifest_key)
    store.put_json(manifest_key, {**manifest, "signature": {**manifest["signature"], "hand": "shadow_lite"}})
    mixed = small_spec(datasets=[DatasetMix(id="sim"), DatasetMix(id="real")])
    with pytest.raises(ValueError, match="differ in hand"):
        train_bc(mixed, run_id(42), store, TENANT)


def test_a_mix_of_state_sizes_is_refused_naming_both_datasets() -> None:
    def dataset(dataset_id: str, hand: HandVariant) -> GraspDataset:
        schema = episode_schema(hand, ["left"], (32, 32), 10)
        return cast(GraspDataset, SimpleNamespace(manifest={"dataset_id": dataset_id}, schema=schema))

    check_shared_sizes([dataset("a", "shadow_hand"), dataset("b", "shadow_hand")])
    with pytest.raises(ValueError, match=r"share the hand: 'a' has state/contacts/action of sizes \[34, 5, 24\], 'b'"):
        check_shared_sizes([dataset("a", "shadow_hand"), dataset("b", "shadow_lite")])


def test_a_nan_in_the_data_fails_the_run_instead_of_saving_nan_weights(store: LocalStore) -> None:
    """A dataset damaged in the store (the importer refuses NaN; nothing else writes it)."""
    path = store.path(
        layout.dataset_prefix(layout.tenant_dataset_id(TENANT, "sim")) + "data/chunk-000/file-000.parquet"
    )
    table = pq.read_table(path)
    action = np.array(table.column("action").combine_chunks().flatten(), np.float32).reshape(len(table), -1)
    action[:, 0] = np.nan
    column = pa.FixedSizeListArray.from_arrays(pa.array(action.reshape(-1)), action.shape[1])
    pq.write_table(table.set_column(table.schema.get_field_index("action"), "action", column), path)
    with pytest.raises(ValueError, match="the loss is nan at epoch 1, step 1"):
        train_bc(small_spec(), run_id(43), store, TENANT)
    record = read_bc_run(store, run_id(43))
    assert record is not None and record.status == "failed" and record.checkpoint is None
