"""The wrist quaternion in a BC policy's input: q and −q are one rotation, so its sign is aligned (nearest the
previous step; an episode's first nearest a reference from the data) the same way in training and at act
time, and a recorded sign flip changes nothing the policy sees."""

import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from dexfactory.bc.data import QUATERNION, align_quaternions, build_data, quaternion_start, raw_states
from dexfactory.bc.policy import BCPolicy, build_net
from dexfactory.datasets import layout
from dexfactory.datasets.features import STATE
from dexfactory.datasets.reader import GraspDataset
from dexfactory.storage import LocalStore
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from tests.bc.conftest import TENANT, small_spec


def wxyz(rotations: Rotation) -> NDArray[np.float32]:
    return np.roll(rotations.as_quat(), 1, axis=-1).astype(np.float32)  # scipy is (x, y, z, w)


def test_aligned_quaternions_are_continuous_and_the_same_rotations() -> None:
    # A hand pointing down (about 180° about a horizontal axis) turning about the vertical: w crosses 0, so
    # "w ≥ 0" would jump; the simulator's signs jump too. Two episodes, every sign drawn at random.
    rng = np.random.default_rng(0)
    yaw = np.linspace(-0.3, 0.3, 20)
    path = Rotation.from_euler("z", yaw[:, None]) * Rotation.from_euler("x", (np.pi + 0.05 * np.sin(6 * yaw))[:, None])
    q = np.concatenate([wxyz(path), wxyz(path[::-1])])
    assert (q[:, 0] > 0).any() and (q[:, 0] < 0).any()
    signs = rng.choice([-1.0, 1.0], len(q)).astype(np.float32)
    episodes = np.repeat([4, 9], 20)
    reference = np.array([0.0, 1.0, 0.0, 0.0], np.float32)
    aligned = align_quaternions(q * signs[:, None], episodes, reference)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", aligned, q)), 1.0, atol=1e-6)  # ±q: the same rotation
    steps = np.einsum("ij,ij->i", aligned[1:], aligned[:-1])
    assert (np.delete(steps, 19) > 0.99).all()  # continuous within each episode
    assert aligned[0] @ reference > 0 and aligned[20] @ reference > 0  # each episode starts on the reference's side
    # Whatever the recorded signs, the aligned quaternions are the same.
    np.testing.assert_array_equal(align_quaternions(q, episodes, reference), aligned)


def flipped(store: LocalStore, target: Path) -> GraspDataset:
    """A copy of the store's 'sim' dataset with the wrist quaternion of every other frame negated (the same
    rotations, as recorded with the other sign)."""
    source = store.path(layout.dataset_prefix(layout.tenant_dataset_id(TENANT, "sim")).rstrip("/"))
    shutil.copytree(source, target)
    start = quaternion_start(GraspDataset(target))
    assert start == 3
    for path in target.glob("data/*/*.parquet"):
        table = pq.read_table(path)
        at = table.schema.get_field_index(STATE)
        column = table.column(at).combine_chunks()
        values = np.asarray(column.flatten(), dtype=np.float32).reshape(len(column), -1).copy()
        values[::2, start : start + 4] *= -1
        negated = pa.FixedSizeListArray.from_arrays(pa.array(values.ravel(), pa.float32()), type=column.type)
        pq.write_table(table.set_column(at, table.schema.field(at), negated), path)
    return GraspDataset(target)


def test_training_and_acting_see_the_same_state_whatever_the_recorded_signs(store: LocalStore, tmp_path: Path) -> None:
    original = GraspDataset(store.path(layout.dataset_prefix(layout.tenant_dataset_id(TENANT, "sim")).rstrip("/")))
    other = flipped(store, tmp_path / "flipped")
    spec = small_spec(optimisation={"batch_size": 16, "epochs": 1, "validation_fraction": 0.0})
    data, normalization = build_data([(original, 1.0)], spec)
    again, same = build_data([(other, 1.0)], spec)
    assert normalization.quaternion is not None and normalization.stats[QUATERNION]["start"] == [3.0]
    assert same.stats == normalization.stats  # the reference and the aligned stats ignore the signs
    np.testing.assert_allclose(again.train[0].state, data.train[0].state, atol=1e-6)
    # The aligned quaternion entries are z-scored by their own moments.
    z = data.train[0].state[:, 3:7]
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-4)

    # At act time, the policy fed an episode's recorded proprioception step by step (signs flipped as
    # recorded) builds exactly the training input of that episode.
    states, episodes = raw_states(other)
    dims = {"state": data.state_dim, "contacts": data.contacts_dim, "action": data.action_dim}
    policy = BCPolicy(net=build_net(spec, dims), spec=spec, normalization=normalization)
    for episode in np.unique(episodes)[:2]:
        policy.reset()
        seen = np.stack([policy.policy_state(s) for s in states[episodes == episode]])
        trained = data.train[0].state[episodes == episode]
        np.testing.assert_allclose(normalization.normalise(STATE, seen), trained, atol=1e-5)
