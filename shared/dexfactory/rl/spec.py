"""A residual-policy training job, typed and validated (API, CLI and the rl worker take this)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, StrictBool, ValidationError, model_validator

from dexfactory.config import RandomizationConfig, RenderConfig, SceneConfig, SimConfig, SuccessConfig
from dexfactory.distributions import AnyObjectDistribution, ObjectDistribution, SkillDistribution
from dexfactory.skill.params import ResidualBounds
from dexfactory.skill.timing import SkillTiming
from dexfactory.strict_spec import StrictSpec

MAX_TIMESTEPS = 50_000_000
#: Widest hidden layer of the policy and value MLPs.
MAX_LAYER_WIDTH = 4096


class PPOParams(StrictSpec):
    """PPO hyperparameters (Schulman et al. 2017; stable-baselines3 names). Defaults are the team's first
    measured recipe: [256, 256] MLP, 2048 steps per update (``n_steps`` is per environment: 1024 × 2 envs),
    batch 256, lr 3e-4 (constant unless ``lr_schedule`` says otherwise), and a small initial action noise
    (std e^-1.6 ≈ 0.2 of the bounds)."""

    learning_rate: float = Field(3e-4, gt=0.0, le=1.0)
    lr_schedule: Literal["constant", "linear"] = Field(
        "constant", description="linear: decay to 0 at total_timesteps, so the last checkpoints change little"
    )
    n_steps: int = Field(1024, ge=16, le=65536)
    batch_size: int = Field(256, ge=8, le=65536)
    n_epochs: int = Field(10, ge=1, le=100)
    gamma: float = Field(0.99, gt=0.0, le=1.0)
    gae_lambda: float = Field(0.95, gt=0.0, le=1.0)
    clip_range: float = Field(0.2, gt=0.0, le=1.0)
    ent_coef: float = Field(0.0, ge=0.0, le=1.0)
    log_std_init: float = Field(-1.6, ge=-5.0, le=1.0)
    net_arch: tuple[Annotated[int, Field(ge=1, le=MAX_LAYER_WIDTH)], ...] = Field(
        (256, 256), min_length=1, max_length=6, strict=False
    )


class HardEpisodeReplay(StrictSpec):
    """Replay of episodes the policy failed (after prioritised level replay, Jiang et al. 2021): the reference
    skill already grasps most shapes, so fresh samples teach little; re-drawing a recently failed (φ, z) with
    probability ``prob`` spends the steps where the residual is needed. A replayed case leaves the buffer once
    it succeeds. Evaluation always uses fresh draws from p(φ) and p(z)."""

    prob: float = Field(0.5, ge=0.0, le=1.0)
    buffer_size: int = Field(256, ge=1, le=100_000)


class RewardWeights(StrictSpec):
    """Weights of the reward r = r_dist + r_force + r_pick + r_smooth (``dexfactory.rl.reward``).

    :param dist: weight of the mean fingertip-to-contact-point distance (per metre).
    :param force: reward for each fingertip whose contact force is in the stable band, averaged.
    :param force_band_n: the stable band of fingertip force magnitudes, newtons (low, high).
    :param pick: per-step bonus while the object is above ``pick_height_m``.
    :param pick_height_m: object height above its resting height that earns ``pick``, metres.
    :param success: bonus on the last step when the success filter accepts the episode.
    :param action_rate: penalty per step on the mean squared change of the normalised residual since the
        previous step (zero before the first), so the residual — and the demonstrations — move smoothly.
    """

    dist: float = Field(2.0, ge=0.0, le=100.0)
    force: float = Field(0.2, ge=0.0, le=100.0)
    force_band_n: tuple[float, float] = Field((0.2, 20.0), strict=False)
    pick: float = Field(1.0, ge=0.0, le=100.0)
    pick_height_m: float = Field(0.03, ge=0.0, le=1.0)
    success: float = Field(5.0, ge=0.0, le=1000.0)
    action_rate: float = Field(0.25, ge=0.0, le=100.0)

    @model_validator(mode="after")
    def _ordered_band(self) -> RewardWeights:
        low, high = self.force_band_n
        if not 0.0 <= low <= high <= 1000.0:
            raise ValueError(f"force_band_n must be 0 <= low <= high <= 1000 newtons, got {self.force_band_n}")
        return self


class TrainingSpec(StrictSpec):
    """Train a residual policy π_θ with PPO on privileged state over the reference grasp skill."""

    skill_distribution: SkillDistribution = SkillDistribution()
    object_distribution: AnyObjectDistribution = ObjectDistribution()
    scene: SceneConfig = SceneConfig()
    randomization: RandomizationConfig = Field(
        RandomizationConfig(), description="the generation jobs' own by default: train where the data is made"
    )
    timing: SkillTiming = SkillTiming()
    success: SuccessConfig = SuccessConfig()
    bounds: ResidualBounds = ResidualBounds()
    ppo: PPOParams = PPOParams()
    total_timesteps: int = Field(200_000, ge=64, le=MAX_TIMESTEPS)
    max_wall_s: float | None = Field(
        None, gt=0.0, description="stop training after this many seconds (then a last evaluation), if sooner"
    )
    n_envs: int = Field(2, ge=1, le=64)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    eval_every_timesteps: int = Field(20_000, ge=64)
    eval_shapes: int = Field(50, ge=1, le=10_000)
    eval_seed: int = Field(12345, ge=0)
    validation_shapes: int = Field(
        200,
        ge=0,
        le=10_000,
        description="fresh shapes the chosen checkpoint and the reference skill are measured on after training, "
        "which selection never saw (0: none); generation's `auto` trusts this figure over the selection's",
    )
    validation_seed: int = Field(54321, ge=0, description="the validation shapes' seed; not eval_seed")
    replay: HardEpisodeReplay = HardEpisodeReplay()
    reward: RewardWeights = RewardWeights()
    shape_in_observation: StrictBool = Field(
        False, description="the policy also observes the object's shape φ (privileged: the simulator knows it)"
    )

    @model_validator(mode="after")
    def _validation_apart_from_selection(self) -> TrainingSpec:
        if self.validation_shapes and self.validation_seed == self.eval_seed:
            raise ValueError(
                f"validation_seed ({self.validation_seed}) must differ from eval_seed: the checkpoint is chosen "
                "on eval_seed's shapes, so they cannot also measure it"
            )
        try:  # the simulation's own checks (whole substeps, a filter that can pass), as a job's spec has them
            self.sim_config  # noqa: B018
        except ValidationError as exc:
            raise ValueError("; ".join(str(e["msg"]).removeprefix("Value error, ") for e in exc.errors())) from None
        return self

    @property
    def sim_config(self) -> SimConfig:
        """The simulation training runs and evaluates in: the spec's scene, randomization, timing and success
        filter, with no rendering (the policy sees the privileged state)."""
        return SimConfig(
            scene=self.scene,
            randomization=self.randomization,
            timing=self.timing,
            success=self.success,
            render=RenderConfig(enabled=False),
        )
