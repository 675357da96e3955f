"""Training data for behaviour cloning: every dataset of a run's mix decoded once into memory, batches sampled
from the arrays by the mix's weights.

Videos are decoded once per run (uint8, resized to ``inputs.image_size``), so a batch costs one gather from
memory rather than a video decode per sample (the per-frame torch dataset re-decodes whole episodes). The
arrays take ``frames × image_size² × 3`` bytes: 4,000 episodes of 43 frames at 96 px are ≈ 4.8 GB.

Each sample's dataset is drawn by the mix's normalised weights, whatever the datasets' sizes (robomimic's and
the seed's co-training: 40 real demos and 4,000 simulated ones sampled 50/50), then a frame uniformly within
it. Episodes are held out for validation per dataset, so no validation frame shares an episode with training.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from dexfactory.bc.images import center_crop, colour_jitter, random_crops, resize_frames, to_model_images
from dexfactory.bc.record import ManifestRef
from dexfactory.bc.spec import BCRunSpec, Inputs
from dexfactory.datasets import layout
from dexfactory.datasets.arrow import feature_values
from dexfactory.datasets.features import ACTION, CONTACTS, EPISODE_INDEX, STATE
from dexfactory.datasets.reader import DatasetError, GraspDataset, cache_root, confined, fetch_verified
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore
from dexfactory.storage.local import LocalStore

#: Vector features z-scored from the datasets' stats. Contacts are binary (0 or 1) and stay as they are.
NORMALISED = (STATE, ACTION)
#: The wrist quaternion's entries in ``observation.state`` (w, x, y, z), found by their names in ``info.json``.
QUATERNION_NAMES = ("wrist_qw", "wrist_qx", "wrist_qy", "wrist_qz")
#: ``Normalization.stats`` key of the quaternion's sign convention: ``start`` (its first entry in the state)
#: and ``reference`` (the hemisphere of an episode's first quaternion).
QUATERNION = "observation.state.wrist_quaternion"
#: Smallest standard deviation a z-score divides by: a dimension that barely varies in the data (a joint at
#: its limit) is not amplified beyond ×100 when it does vary at test time.
MIN_STD = {STATE: 1e-2, ACTION: 1e-6}


class BCDataError(ValueError):
    """A dataset of the mix is missing or lacks what the run needs; the message says which and what."""


# --------------------------------------------------------------------------- datasets from the store
def open_store_dataset(store: ObjectStore, store_dataset_id: str) -> tuple[GraspDataset, ManifestRef]:
    """A finalized dataset of the store (``datasets/<store_dataset_id>/``), opened from local disk, and the
    reference the run record keeps (the SHA-256 of the manifest's bytes as read now).

    A local folder store is read in place; any other store is copied once into the local cache
    (``DEXFACTORY_CACHE``), keyed by the manifest's hash, every file checked against the manifest.
    """
    prefix = layout.dataset_prefix(store_dataset_id)
    try:
        manifest_bytes = store.get_bytes(prefix + layout.MANIFEST_PATH)
    except ObjectNotFoundError:
        raise BCDataError(f"dataset {store_dataset_id!r} does not exist or is not finalized yet") from None
    digest = hashlib.sha256(manifest_bytes).hexdigest()
    try:
        if isinstance(store, LocalStore):
            root = store.path(prefix.rstrip("/"))
        else:
            root = confined(cache_root(), f"bc/{store_dataset_id}/{digest[:16]}")
            fetch_verified(store, prefix, manifest_bytes, root)
        dataset = GraspDataset(root)
    except DatasetError as exc:
        raise BCDataError(f"dataset {store_dataset_id!r}: {exc}") from None
    if hashlib.sha256((root / layout.MANIFEST_PATH).read_bytes()).hexdigest() != digest:
        raise BCDataError(f"dataset {store_dataset_id!r} changed while it was opened; try again")
    ref = ManifestRef(
        dataset_id=store_dataset_id,
        manifest_sha256=digest,
        episodes=dataset.num_episodes,
        frames=int(dataset.info["total_frames"]),
    )
    return dataset, ref


# --------------------------------------------------------------------------- the wrist quaternion's sign
def quaternion_start(dataset: GraspDataset) -> int | None:
    """Where the wrist quaternion (``QUATERNION_NAMES``, in order) starts in the dataset's
    ``observation.state``; None when its entries are not named so (an imported dataset's may be other)."""
    names = list(dataset.schema[STATE].names or ())
    for i in range(len(names) - len(QUATERNION_NAMES) + 1):
        if tuple(names[i : i + len(QUATERNION_NAMES)]) == QUATERNION_NAMES:
            return i
    return None


def align_quaternions(
    q: NDArray[np.float32], episode_index: NDArray[np.int64], reference: NDArray[np.float32]
) -> NDArray[np.float32]:
    """Unit quaternions (N, 4) of frames grouped by episode in order, each sign chosen so that it is on the side
    of the one before it (q_t · q_{t−1} ≥ 0), an episode's first on the side of ``reference``.

    q and −q are one rotation; the simulator's conversion picks a sign by the largest component, so a
    recorded quaternion jumps to its antipode when that changes, and a fixed rule (w ≥ 0) jumps wherever
    w crosses 0 — as it does for a hand pointing down (a rotation of about 180°). The sign nearest the previous
    step is continuous; ``BCPolicy`` applies the same rule step by step at act time."""
    n = len(q)
    if n == 0:
        return q
    starts = np.flatnonzero(np.concatenate([[True], np.diff(episode_index) != 0]))
    negative = np.empty(n, dtype=bool)
    negative[1:] = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0
    negative[starts] = q[starts] @ reference < 0
    flips = np.cumsum(negative)
    before = flips[starts] - negative[starts]  # flips before each episode's first frame
    parity = flips - np.repeat(before, np.diff(np.concatenate([starts, [n]])))
    aligned: NDArray[np.float32] = np.where((parity % 2 == 1)[:, None], -q, q).astype(np.float32)
    return aligned


def reference_quaternion(parts: Sequence[tuple[NDArray[np.float32], float]]) -> NDArray[np.float32]:
    """The mean orientation of the quaternions of each part, weighted by the part's weight (per part, not per
    frame): the principal eigenvector of Σ w q qᵀ, which is the same for q and −q (Markley's average), sign
    fixed so that its largest component is positive."""
    scatter = np.zeros((4, 4))
    for q, weight in parts:
        if len(q):
            scatter += weight * (q.T.astype(np.float64) @ q.astype(np.float64)) / len(q)
    vector = np.linalg.eigh(scatter)[1][:, -1]
    if vector[np.argmax(np.abs(vector))] < 0:
        vector = -vector
    return vector.astype(np.float32)


# --------------------------------------------------------------------------- normalisation
@dataclass(frozen=True)
class Normalization:
    """Mean and standard deviation of each z-scored vector feature (``NORMALISED``), as plain lists."""

    stats: dict[str, dict[str, list[float]]]

    def mean(self, key: str) -> NDArray[np.float32]:
        return np.asarray(self.stats[key]["mean"], dtype=np.float32)

    def std(self, key: str) -> NDArray[np.float32]:
        return np.asarray(self.stats[key]["std"], dtype=np.float32)

    def normalise(self, key: str, x: NDArray[np.float32]) -> NDArray[np.float32]:
        return ((x - self.mean(key)) / self.std(key)).astype(np.float32)

    def denormalise(self, key: str, z: NDArray[np.float32]) -> NDArray[np.float32]:
        return (z * self.std(key) + self.mean(key)).astype(np.float32)

    @property
    def quaternion(self) -> tuple[int, NDArray[np.float32]] | None:
        """(start in the state, reference) of the wrist quaternion whose sign the policy's input aligns
        (``align_quaternions``); None: the state is taken as recorded (an older checkpoint, or a dataset whose
        state names no quaternion)."""
        entry = self.stats.get(QUATERNION)
        if entry is None:
            return None
        return int(entry["start"][0]), np.asarray(entry["reference"], dtype=np.float32)

    def with_aligned_quaternions(
        self, start: int, parts: Sequence[tuple[NDArray[np.float32], NDArray[np.int64], float]]
    ) -> Normalization:
        """These stats with the wrist quaternion's sign convention added and its entries' mean and standard
        deviation those of the aligned quaternions (the datasets' ``stats.json`` has the recorded signs'):
        ``parts`` are each dataset's raw states (frames grouped by episode), episode indices and weight."""
        quats = [(state[:, start : start + 4], episodes, w) for state, episodes, w in parts]
        reference = reference_quaternion([(q, w) for q, _, w in quats])
        aligned = [(align_quaternions(q, episodes, reference).astype(np.float64), w) for q, episodes, w in quats]
        total = sum(w for _, w in aligned)
        mean = sum(q.mean(axis=0) * (w / total) for q, w in aligned)
        second = sum((q**2).mean(axis=0) * (w / total) for q, w in aligned)
        std = np.maximum(np.sqrt(np.maximum(np.asarray(second) - np.asarray(mean) ** 2, 0.0)), MIN_STD[STATE])
        state_mean, state_std = list(self.stats[STATE]["mean"]), list(self.stats[STATE]["std"])
        state_mean[start : start + 4] = np.asarray(mean).tolist()
        state_std[start : start + 4] = std.tolist()
        return Normalization(
            {
                **self.stats,
                STATE: {"mean": state_mean, "std": state_std},
                QUATERNION: {"start": [float(start)], "reference": reference.tolist()},
            }
        )

    @classmethod
    def combine(cls, parts: Sequence[tuple[dict[str, Any], float]]) -> Normalization:
        """The mean and standard deviation of the mixture the batches sample: each dataset's
        ``meta/stats.json`` moments weighted by its normalised mixing weight (not by its frame count, which
        would let a large simulated dataset set the scale of a 50/50 mix)."""
        total = sum(w for _, w in parts)
        out: dict[str, dict[str, list[float]]] = {}
        for key in NORMALISED:
            mean = sum(np.asarray(s[key]["mean"], np.float64) * (w / total) for s, w in parts)
            second = sum(
                (np.asarray(s[key]["std"], np.float64) ** 2 + np.asarray(s[key]["mean"], np.float64) ** 2) * (w / total)
                for s, w in parts
            )
            std = np.sqrt(np.maximum(np.asarray(second) - np.asarray(mean) ** 2, 0.0))
            std = np.maximum(std, MIN_STD[key])
            out[key] = {"mean": np.asarray(mean).tolist(), "std": std.tolist()}
        return cls(out)


# --------------------------------------------------------------------------- the arrays
@dataclass
class EpisodeArrays:
    """The frames of some episodes of one dataset, in memory.

    :param images: (N, S, S, 3) uint8, or None when the run uses no image.
    :param state: (N, Ds) normalised proprioception.
    :param contacts: (N, Dc) binarized contacts.
    :param actions: (N, Da) normalised actions.
    :param targets: (N, chunk) frame indices of each frame's next ``chunk`` actions, the last action of the
        episode repeated past its end.
    """

    images: NDArray[np.uint8] | None
    state: NDArray[np.float32]
    contacts: NDArray[np.float32]
    actions: NDArray[np.float32]
    targets: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.state)


def chunk_targets(episode_index: NDArray[np.int64], chunk: int) -> NDArray[np.int64]:
    """For frames grouped by episode in order, the indices of each frame's next ``chunk`` actions, clipped to
    the episode's last frame (pad by repeating the last action)."""
    n = len(episode_index)
    change = np.flatnonzero(np.diff(episode_index)) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [n]])
    last = np.repeat(ends - 1, ends - starts)
    targets: NDArray[np.int64] = np.minimum(np.arange(n)[:, None] + np.arange(chunk)[None, :], last[:, None])
    return targets.astype(np.int64)


def episode_indices(dataset: GraspDataset) -> NDArray[np.int64]:
    """The dataset's episode indices as its frames name them, ascending: 0..n-1 for a generated dataset, any
    distinct integers for an imported one."""
    table = dataset.table([EPISODE_INDEX])
    return np.unique(feature_values(table, dataset.schema[EPISODE_INDEX])[:, 0].astype(np.int64))


def load_episodes(
    dataset: GraspDataset, episodes: NDArray[np.int64], inputs: Inputs, normalization: Normalization, chunk: int
) -> EpisodeArrays:
    """Decode and gather the given episodes of ``dataset`` (by their ``episode_index``; each video decoded
    once)."""
    table = dataset.table([STATE, CONTACTS, ACTION, EPISODE_INDEX])
    ep = feature_values(table, dataset.schema[EPISODE_INDEX])[:, 0].astype(np.int64)
    order = np.argsort(ep, kind="stable")
    ep = ep[order]
    keep = np.isin(ep, episodes)
    rows = order[keep]
    ep = ep[keep]
    vectors = {k: feature_values(table, dataset.schema[k])[rows].astype(np.float32) for k in (STATE, CONTACTS, ACTION)}
    images: NDArray[np.uint8] | None = None
    if inputs.image:
        if inputs.camera not in dataset.cameras:
            raise BCDataError(
                f"dataset {dataset.manifest['dataset_id']!r} has no camera {inputs.camera!r} (it has {dataset.cameras})"
            )
        size = inputs.image_size
        images = np.empty((len(ep), size, size, 3), dtype=np.uint8)
        at = 0
        for e, n in zip(*np.unique(ep, return_counts=True), strict=True):
            try:
                frames = resize_frames(dataset.episode_frames(int(e), inputs.camera), size)
            except DatasetError as exc:
                raise BCDataError(str(exc)) from None
            if len(frames) != n:
                raise BCDataError(f"episode {e}: {len(frames)} video frames for {n} data rows")
            images[at : at + n] = frames
            at += n
    state = vectors[STATE]
    if normalization.quaternion is not None:
        start, reference = normalization.quaternion
        state[:, start : start + 4] = align_quaternions(state[:, start : start + 4], ep, reference)
    return EpisodeArrays(
        images=images,
        state=normalization.normalise(STATE, state),
        contacts=vectors[CONTACTS],
        actions=normalization.normalise(ACTION, vectors[ACTION]),
        targets=chunk_targets(ep, chunk),
    )


def split_episodes(
    episodes: NDArray[np.int64], fraction: float, rng: np.random.Generator
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(train, validation) subsets of the episode indices ``episodes`` (whatever they are: an imported
    dataset's need not be 0..n-1), each ascending: ``round(fraction × n)`` episodes held out (at least one
    when the fraction is positive and there are two or more episodes; never all)."""
    episodes = np.asarray(episodes, dtype=np.int64)
    n_episodes = len(episodes)
    n_val = 0 if fraction <= 0 or n_episodes < 2 else min(max(1, round(fraction * n_episodes)), n_episodes - 1)
    perm = episodes[rng.permutation(n_episodes)]
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


@dataclass
class Batch:
    """One batch, ready for the model: images (B, 3, crop, crop) in [0, 1] (or None), state, contacts,
    normalised action chunks (B, chunk, Da), and each sample's dataset (its index in the mix)."""

    images: torch.Tensor | None
    state: torch.Tensor
    contacts: torch.Tensor
    actions: torch.Tensor
    origin: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.origin)


class MixedBCData:
    """A run's training and validation frames, per dataset of the mix, and the mixing sampler.

    :param parts: per dataset (train arrays, validation arrays, weight).
    """

    def __init__(self, parts: Sequence[tuple[EpisodeArrays, EpisodeArrays, float]], spec: BCRunSpec) -> None:
        self.train = [p[0] for p in parts]
        self.val = [p[1] for p in parts]
        if any(len(t) == 0 for t in self.train):
            raise BCDataError("every dataset of the mix needs at least one training episode")
        weights = np.asarray([p[2] for p in parts], dtype=np.float64)
        self.weights = weights / weights.sum()
        self.spec = spec
        first = self.train[0]  # build_data checked that every dataset's sizes are these
        self.state_dim, self.contacts_dim = first.state.shape[1], first.contacts.shape[1]
        self.action_dim = first.actions.shape[1]

    @property
    def train_frames(self) -> int:
        return sum(len(t) for t in self.train)

    @property
    def val_frames(self) -> int:
        return sum(len(v) for v in self.val)

    def _gather(self, arrays: EpisodeArrays, index: NDArray[np.int64], rng: np.random.Generator | None) -> Batch:
        inputs = self.spec.inputs
        images = None
        if arrays.images is not None:
            if rng is None:
                crops = center_crop(arrays.images[index], inputs.crop)
                images = to_model_images(crops)
            else:
                images = colour_jitter(
                    to_model_images(random_crops(arrays.images, index, inputs.crop, rng)), self.spec.augmentation, rng
                )
        return Batch(
            images=images,
            state=torch.from_numpy(arrays.state[index]),
            contacts=torch.from_numpy(arrays.contacts[index]),
            actions=torch.from_numpy(arrays.actions[arrays.targets[index]]),
            origin=np.zeros(len(index), dtype=np.int64),
        )

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        """A training batch: each sample's dataset drawn by the mix's weights, then a frame uniformly within
        it; random crop and colour jitter applied. Samples come grouped by dataset (``origin`` says which)."""
        counts = np.bincount(rng.choice(len(self.train), size=batch_size, p=self.weights), minlength=len(self.train))
        parts = [
            self._gather(arrays, rng.integers(0, len(arrays), int(n)), rng)
            for arrays, n in zip(self.train, counts, strict=True)
            if n
        ]
        origin = np.repeat(np.arange(len(self.train), dtype=np.int64), counts)
        if len(parts) == 1:
            parts[0].origin = origin
            return parts[0]
        images = [p.images for p in parts if p.images is not None]
        return Batch(
            images=torch.cat(images) if images else None,
            state=torch.cat([p.state for p in parts]),
            contacts=torch.cat([p.contacts for p in parts]),
            actions=torch.cat([p.actions for p in parts]),
            origin=origin,
        )

    def validation_batches(self, batch_size: int) -> Iterator[tuple[int, Batch]]:
        """Every validation frame once, centre-cropped and unjittered, as (dataset, batch) pairs (one batch
        in memory at a time)."""
        for d, arrays in enumerate(self.val):
            for start in range(0, len(arrays), batch_size):
                index = np.arange(start, min(start + batch_size, len(arrays)), dtype=np.int64)
                batch = self._gather(arrays, index, None)
                batch.origin[:] = d
                yield d, batch


def raw_states(dataset: GraspDataset) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """Every frame's ``observation.state`` as recorded, grouped by episode in order, and its episode index."""
    table = dataset.table([STATE, EPISODE_INDEX])
    ep = feature_values(table, dataset.schema[EPISODE_INDEX])[:, 0].astype(np.int64)
    order = np.argsort(ep, kind="stable")
    state = feature_values(table, dataset.schema[STATE])[order].astype(np.float32)
    return state, ep[order]


def stats_of(dataset: GraspDataset) -> dict[str, Any]:
    """The dataset's ``meta/stats.json``, checked to hold the z-scored features."""
    path = Path(dataset.root) / layout.STATS_PATH
    stats: dict[str, Any] = json.loads(path.read_text())
    missing = [k for k in NORMALISED if k not in stats]
    if missing:
        raise BCDataError(f"dataset {dataset.manifest['dataset_id']!r}: {layout.STATS_PATH} lacks {missing}")
    return stats


def check_shared_sizes(datasets: Sequence[GraspDataset]) -> None:
    """Refuse a mix whose datasets' state, contacts or action differ in size: recorded with different hands,
    they cannot train one policy."""
    keys = (STATE, CONTACTS, ACTION)
    sizes = [(ds.manifest["dataset_id"], [ds.schema[k].shape[0] for k in keys]) for ds in datasets]
    first_id, first = sizes[0]
    for dataset_id, other in sizes[1:]:
        if other != first:
            raise BCDataError(
                f"the datasets of a mix must share the hand: {first_id!r} has state/contacts/action of sizes "
                f"{first}, {dataset_id!r} of {other}"
            )


def build_data(
    datasets: Sequence[tuple[GraspDataset, float]],
    spec: BCRunSpec,
    normalization: Normalization | None = None,
) -> tuple[MixedBCData, Normalization]:
    """Decode every dataset of the mix once and split it by episode; ``normalization`` given (a fine-tuned
    run keeps its parent's, so the weights mean what they meant, with its quaternion convention), else
    combined from the datasets' stats, with the wrist quaternion's sign aligned (``align_quaternions``)."""
    check_shared_sizes([ds for ds, _ in datasets])
    if normalization is None:
        normalization = Normalization.combine([(stats_of(ds), w) for ds, w in datasets])
        starts = {quaternion_start(ds) for ds, _ in datasets}
        start = starts.pop() if len(starts) == 1 else None
        if start is not None:  # every dataset names its wrist quaternion, in the same place
            normalization = normalization.with_aligned_quaternions(start, [(*raw_states(ds), w) for ds, w in datasets])
    rng = np.random.default_rng([spec.seed, 1])
    parts = []
    for dataset, weight in datasets:
        train_eps, val_eps = split_episodes(episode_indices(dataset), spec.optimisation.validation_fraction, rng)
        chunk = spec.model.chunk
        train = load_episodes(dataset, train_eps, spec.inputs, normalization, chunk)
        val = load_episodes(dataset, val_eps, spec.inputs, normalization, chunk)
        parts.append((train, val, weight))
    return MixedBCData(parts, spec), normalization
