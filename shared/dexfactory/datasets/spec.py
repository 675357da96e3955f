"""A generation job: what to generate, typed and validated (the API, SDK and CLI all take this)."""

from __future__ import annotations

import hashlib
import math
import re

from pydantic import Field, StrictBool, ValidationError, field_validator, model_validator

from dexfactory.config import RandomizationConfig, RenderConfig, SceneConfig, SimConfig, SuccessConfig
from dexfactory.distributions import AnyObjectDistribution, ObjectDistribution, SkillDistribution
from dexfactory.skill.timing import SkillTiming
from dexfactory.strict_spec import StrictSpec

#: Largest job one request may ask for; the API can lower it through its settings.
MAX_TRAJECTORIES = 100_000
DATASET_ID = r"^[a-z0-9][a-z0-9_\-]{0,62}$"
MAX_DATASET_ID_LENGTH = 63
#: A job's kept rejected episodes go to the dataset "<id>-rejected": ids ending in it are not a user's to take.
REJECTED_SUFFIX = "-rejected"
#: Frames a shard holds in memory before encoding (decoded RGB); keeps one request from exhausting a worker.
MAX_SHARD_FRAMES_GB = 4.0
DEFAULT_TASK = "Grasp the object on the table and lift it."
#: The largest job seed: exact as a JSON number everywhere, a browser's doubles included (2**53 - 1).
MAX_SEED = 2**53 - 1
#: A job's ``policy`` when it names none: the factory's default for its hand and timing, chosen at submission.
AUTO_POLICY = "auto"


class DatasetTarget(StrictSpec):
    """Where the episodes go: a new dataset, or appended to an existing one (``append=True``)."""

    id: str = Field(pattern=DATASET_ID, description="dataset id: lower-case letters, digits, '_' and '-'")
    append: StrictBool = False

    @field_validator("id")
    @classmethod
    def _not_reserved(cls, value: str) -> str:
        if value.endswith(REJECTED_SUFFIX):
            raise ValueError(
                f"dataset ids ending in {REJECTED_SUFFIX!r} are reserved for the rejected episodes of keep_rejected "
                f"jobs (a job of dataset 'x' with keep_rejected writes them to 'x{REJECTED_SUFFIX}'): pick another id"
            )
        return value


def rejected_dataset_id(dataset_id: str) -> str:
    """Where a job's kept rejected episodes go."""
    return dataset_id + REJECTED_SUFFIX


class GenerationSpec(StrictSpec):
    """``num_trajectories`` accepted grasp demonstrations from p(z) and p(φ), in shards of ``shard_size``.

    :param policy: "reference" for the zero residual, a residual policy id, or "auto": when the job is
        submitted, the shipped default residual if it serves the job's hand and timing and beats the
        reference skill, else "reference" (the job's record names the one chosen).
    :param max_attempts_per_trajectory: attempt budget of each trajectory slot: a slot retries with its own
        seeds until a grasp is accepted or the budget is spent (then the job reports the shortfall).
    :param keep_rejected: also store rejected episodes, flagged, for people who study failures.
    """

    skill_distribution: SkillDistribution = SkillDistribution()
    object_distribution: AnyObjectDistribution = ObjectDistribution()
    num_trajectories: int = Field(24, ge=1, le=MAX_TRAJECTORIES)
    policy: str = Field(AUTO_POLICY, min_length=1, max_length=128)
    scene: SceneConfig = SceneConfig()
    render: RenderConfig = RenderConfig()
    randomization: RandomizationConfig = RandomizationConfig()
    timing: SkillTiming = SkillTiming()
    success: SuccessConfig = SuccessConfig()
    seed: int = Field(0, ge=0, le=MAX_SEED)
    shard_size: int = Field(8, ge=1, le=1000)
    max_attempts_per_trajectory: int = Field(8, ge=1, le=100)
    keep_rejected: StrictBool = False
    dataset: DatasetTarget | None = Field(
        None, description="where the episodes go; none: a new dataset named after the job, when it is submitted"
    )
    task: str = Field(DEFAULT_TASK, min_length=1, max_length=500)

    @field_validator("policy")
    @classmethod
    def _policy_id(cls, value: str) -> str:
        if value != "reference" and not re.match(r"^[A-Za-z0-9][A-Za-z0-9_\-.]*$", value):
            raise ValueError("policy must be 'reference' or a checkpoint id (letters, digits, '_', '-', '.')")
        return value

    @model_validator(mode="after")
    def _check_video(self) -> GenerationSpec:
        longest = MAX_DATASET_ID_LENGTH - len(REJECTED_SUFFIX)
        if self.keep_rejected and self.dataset is not None and len(self.dataset.id) > longest:
            raise ValueError(
                f"with keep_rejected the dataset id may have at most {longest} characters (the rejected episodes "
                f"go to '<id>{REJECTED_SUFFIX}', which must be a valid id too), got {len(self.dataset.id)}"
            )
        if self.render.enabled and (self.render.width % 2 or self.render.height % 2):
            raise ValueError("render width and height must be even (H.264 video)")
        if abs(self.timing.control_hz - round(self.timing.control_hz)) > 1e-9:
            raise ValueError("timing.control_hz must be a whole number: it is the dataset's frame rate (fps)")
        try:
            config = self.sim_config  # its own checks (whole substeps, a filter that can pass) apply here
        except ValidationError as exc:
            raise ValueError("; ".join(str(e["msg"]).removeprefix("Value error, ") for e in exc.errors())) from None
        if config.render.enabled:
            t = config.timing
            steps = round((t.approach_s + t.close_s + t.lift_s + t.hold_s) * t.control_hz)
            frame_bytes = config.render.width * config.render.height * 3 * len(config.render.cameras)
            kept = self.shard_size * (self.max_attempts_per_trajectory if self.keep_rejected else 1)
            gb = kept * steps * frame_bytes / 1e9
            if gb > MAX_SHARD_FRAMES_GB:
                raise ValueError(
                    f"a shard would hold up to {gb:.1f} GB of frames in memory (limit {MAX_SHARD_FRAMES_GB} GB): "
                    "lower shard_size, the image size or the number of cameras"
                )
        return self

    @property
    def sim_config(self) -> SimConfig:
        return SimConfig(
            scene=self.scene,
            render=self.render,
            randomization=self.randomization,
            timing=self.timing,
            success=self.success,
        )

    @property
    def target(self) -> DatasetTarget:
        """The dataset the episodes go to (a submitted job's spec always names one)."""
        if self.dataset is None:
            raise ValueError("this spec names no dataset yet: a job's submission names it")
        return self.dataset

    @property
    def num_shards(self) -> int:
        return math.ceil(self.num_trajectories / self.shard_size)

    def shard_target(self, index: int) -> int:
        """Accepted episodes shard ``index`` must produce."""
        if not 0 <= index < self.num_shards:
            raise IndexError(f"shard {index} of a job with {self.num_shards} shards")
        return min(self.shard_size, self.num_trajectories - index * self.shard_size)


def spec_digest(spec: GenerationSpec) -> str:
    """SHA-256 (hex) of the validated spec, defaults filled in, so two bodies that mean the same job digest
    the same: the Idempotency-Key check compares it, and an embedded job is named by a prefix of it.
    Canonical because pydantic writes every field, in declaration order."""
    return spec_json_digest(spec.model_dump_json())


def spec_json_digest(spec_json: str) -> str:
    """``spec_digest`` of the spec whose ``model_dump_json()`` is ``spec_json``."""
    return hashlib.sha256(spec_json.encode()).hexdigest()
