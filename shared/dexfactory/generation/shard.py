"""One shard of a generation job: roll out until the shard has its accepted episodes, then store them.

Seeds derive from the job seed and the shard index only (numpy SeedSequence), so a shard's content does
not depend on which worker runs it, when, or how many workers there are. A shard's objects have
deterministic keys; its record (``shard.json``) is written last, so a shard killed mid-write leaves no
record and is simply run again; a shard that has a record is never run twice.
"""

from __future__ import annotations

import hashlib
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from dexfactory.datasets import layout, video
from dexfactory.datasets.arrow import frame_table, parquet_bytes
from dexfactory.datasets.features import (
    ACTION,
    CONTACTS,
    EPISODE_INDEX,
    FRAME_INDEX,
    INDEX,
    PRIVILEGED,
    STATE,
    TASK_INDEX,
    TIMESTAMP,
    EpisodeSchema,
)
from dexfactory.datasets.spec import GenerationSpec
from dexfactory.datasets.stats import image_moments
from dexfactory.distributions import LibraryObjects
from dexfactory.generation.hand_schema import episode_schema
from dexfactory.objects.library import ObjectLibrary, draw_objects
from dexfactory.sim.render import FrameRenderer, renderer_for
from dexfactory.sim.rollout import Episode, rollout
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.grasp_skill import GraspSkill, ResidualPolicy
from dexfactory.skill.params import ResidualBounds
from dexfactory.storage.base import ObjectStore


@dataclass(frozen=True)
class ShardProgress:
    shard_index: int
    attempted: int
    accepted: int
    target: int


ProgressCallback = Callable[[ShardProgress], None]


def slot_seed_sequence(job_seed: int, slot: int) -> np.random.SeedSequence:
    """Seeds of trajectory slot ``slot`` (0 … num_trajectories − 1): its shapes, approaches, randomization.

    Seeds belong to slots, not shards, so the dataset is the same whatever the shard size or the number and
    order of workers.
    """
    return np.random.SeedSequence(entropy=job_seed, spawn_key=(slot,))


def episode_metadata(ep: Episode, slot: int, attempt: int, accepted: bool, policy_id: str) -> dict[str, Any]:
    """Our per-episode record beside LeRobot's: everything needed to see what the episode was."""
    return {
        "slot": slot,
        "attempt": attempt,
        "accepted": accepted,
        "length": ep.length,
        "seed": ep.seed,
        "shape": ep.shape.to_dict(),
        "skill": ep.skill.to_dict(),
        "object_start_pose": [float(v) for v in ep.object_start_pose],
        "randomization": ep.draw.to_dict(),
        "verdict": ep.verdict.to_dict(),
        "policy": policy_id,
    }


def attempt_record(ep: Episode, slot: int, attempt: int) -> dict[str, Any]:
    """One attempt as the shard record lists it, kept or not: what was tried and the filter's verdict."""
    return {"slot": slot, "attempt": attempt, "shape": ep.shape.to_dict(), "skill": ep.skill.to_dict(),
            "seed": ep.seed, "success": ep.success, "reason": ep.verdict.reason}  # fmt: skip


def _table(kept: list[Episode], schema: EpisodeSchema, fps: int) -> pa.Table:
    lengths = [ep.length for ep in kept]
    frame_index = np.concatenate([np.arange(n) for n in lengths]).astype(np.int64)
    episode_index = np.concatenate([np.full(n, k) for k, n in enumerate(lengths)]).astype(np.int64)
    return frame_table(schema, {
        STATE: np.concatenate([ep.state for ep in kept]),
        CONTACTS: np.concatenate([ep.contacts for ep in kept]),
        PRIVILEGED: np.concatenate([ep.privileged for ep in kept]),
        ACTION: np.concatenate([ep.action for ep in kept]),
        TIMESTAMP: (frame_index / fps).astype(np.float32),
        FRAME_INDEX: frame_index,
        EPISODE_INDEX: episode_index,
        INDEX: np.arange(len(frame_index), dtype=np.int64),
        TASK_INDEX: np.zeros(len(frame_index), dtype=np.int64),
    })  # fmt: skip


def _policy_bounds(policy: ResidualPolicy | None, spec: GenerationSpec) -> ResidualBounds | None:
    """The residual bounds the policy was trained with; refuses a policy trained for another hand or timing."""
    training = getattr(policy, "training", None)
    if training is None:
        return None
    if training.scene.hand != spec.scene.hand or training.timing != spec.timing:  # the job path says why
        raise ValueError(f"policy {spec.policy!r} was trained for another hand or skill timing than this job's")
    bounds: ResidualBounds = training.bounds
    return bounds


@dataclass
class ShardEpisodes:
    """What a shard generated, before it is written: kept episodes, their metadata, every attempt."""

    shard_index: int
    target: int
    kept: list[Episode]
    meta: list[dict[str, Any]]
    attempts: list[dict[str, Any]]

    @property
    def attempted(self) -> int:
        return len(self.attempts)

    @property
    def accepted(self) -> int:
        return sum(a["success"] for a in self.attempts)


def generate_shard(
    spec: GenerationSpec,
    shard_index: int,
    *,
    policy: ResidualPolicy | None = None,
    sim: GraspSimulation | None = None,
    renderer: FrameRenderer | None = None,
    progress: ProgressCallback | None = None,
    library: ObjectLibrary | None = None,
) -> ShardEpisodes:
    """Roll out the shard's trajectory slots; each slot retries with its own seeds until one grasp is
    accepted or its attempt budget is spent. ``library``: where a job on library objects finds them."""
    config = spec.sim_config
    sim = sim or GraspSimulation(config)
    renderer = renderer or renderer_for(config.render)
    skill = GraspSkill(policy, bounds=_policy_bounds(policy, spec))
    out = ShardEpisodes(shard_index, spec.shard_target(shard_index), [], [], [])
    first_slot = shard_index * spec.shard_size
    for slot in range(first_slot, first_slot + out.target):
        rng = np.random.default_rng(slot_seed_sequence(spec.seed, slot))
        for attempt in range(spec.max_attempts_per_trajectory):  # counted per slot: independent of sharding
            shape = draw_objects(spec.object_distribution, rng, 1, library)[0]
            z = spec.skill_distribution.sample(rng, 1)[0]
            ep_seed = int(rng.integers(0, 2**31 - 1))
            ep = rollout(
                sim, shape, z, ep_seed, grasp_skill=skill, renderer=renderer, render_rejected=spec.keep_rejected
            )
            out.attempts.append(attempt_record(ep, slot, attempt))
            if ep.success or spec.keep_rejected:
                out.kept.append(ep)
                out.meta.append(episode_metadata(ep, slot, attempt, ep.success, spec.policy))
            if progress is not None:
                progress(ShardProgress(shard_index, out.attempted, out.accepted, out.target))
            if ep.success:
                break
    return out


def write_shard(spec: GenerationSpec, job_id: str, episodes: ShardEpisodes, store: ObjectStore) -> dict[str, Any]:
    """Store a shard: its data file, one MP4 per camera, then its record (last). Returns the record."""
    config = spec.sim_config
    fps = round(config.timing.control_hz)
    index, kept = episodes.shard_index, episodes.kept
    meta = [dict(m) for m in episodes.meta]  # the record adds file offsets and image moments
    files: dict[str, dict[str, Any]] = {}

    def put(key: str, data: bytes, content_type: str) -> None:
        store.put_bytes(key, data, content_type)
        files[key] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}

    offset = 0
    for ep, m in zip(kept, meta, strict=True):
        m["from_frame"] = offset
        offset += ep.length
    cameras = list(config.render.cameras) if config.render.enabled else []
    image_size = (config.render.height, config.render.width)
    if kept:
        schema = episode_schema(config.scene.hand, cameras, image_size, fps)
        put(
            layout.shard_data_key(job_id, index),
            parquet_bytes(_table(kept, schema, fps)),
            "application/vnd.apache.parquet",
        )
        for camera in cameras:
            for ep, m in zip(kept, meta, strict=True):
                m.setdefault("image_moments", {})[camera] = image_moments(ep.frames[camera])
            with tempfile.TemporaryDirectory() as tmp:
                frames = np.concatenate([ep.frames[camera] for ep in kept])
                declared = schema[layout.image_key(camera)].shape
                if frames.shape[1:] != declared:
                    raise ValueError(f"camera {camera!r}: frames of {frames.shape[1:]}, the schema declares {declared}")
                path = video.encode(frames, Path(tmp) / "video.mp4", fps)
                put(layout.shard_video_key(job_id, index, camera), path.read_bytes(), "video/mp4")
    record = {
        "job_id": job_id, "shard_index": index, "target": episodes.target,
        "attempted": episodes.attempted, "accepted": episodes.accepted,
        "budget_exhausted": episodes.accepted < episodes.target, "fps": fps, "cameras": cameras,
        "image_size": list(image_size),
        "episodes": meta, "attempts": episodes.attempts, "files": files,
    }  # fmt: skip
    record_key = layout.shard_record_key(job_id, index)
    store.put_json(record_key, record)  # last: the shard now counts as done
    stored: dict[str, Any] = store.get_json(record_key)  # the same value a later call returns
    return stored


def run_shard(
    spec: GenerationSpec,
    job_id: str,
    shard_index: int,
    store: ObjectStore,
    *,
    policy: ResidualPolicy | None = None,
    sim: GraspSimulation | None = None,
    renderer: FrameRenderer | None = None,
    progress: ProgressCallback | None = None,
) -> dict[str, Any]:
    """Generate, store and record one shard; returns its record (the existing one if already done)."""
    record_key = layout.shard_record_key(job_id, shard_index)
    if store.exists(record_key):
        existing: dict[str, Any] = store.get_json(record_key)
        return existing
    library = ObjectLibrary(store) if isinstance(spec.object_distribution, LibraryObjects) else None
    episodes = generate_shard(
        spec, shard_index, policy=policy, sim=sim, renderer=renderer, progress=progress, library=library
    )
    return write_shard(spec, job_id, episodes, store)
