"""Typed configuration: the single source of truth for the scene, rendering, randomization and the success
filter (the skill's timing is the skill's own, ``dexfactory.skill.timing``). Every config is a frozen
pydantic model, so it validates on construction (clear errors at every boundary) and serialises into job
specs and manifests unchanged.
"""

from __future__ import annotations

import math
from typing import ClassVar, Literal

from pydantic import Field, field_validator, model_validator

from dexfactory.distributions import Constant, Distribution, Uniform, check_support
from dexfactory.skill.hand_info import HandVariant
from dexfactory.skill.timing import SkillTiming
from dexfactory.strict_spec import StrictSpec

#: The scene's cameras (``dexfactory.sim.scene`` builds them).
CAMERA_NAMES = ("left", "right", "overview", "closeup")
CameraName = Literal["left", "right", "overview", "closeup"]


class WristMotionConfig(StrictSpec):
    """How the arm moves the wrist toward each commanded pose within a control step
    (``dexfactory.sim.wrist_motion``): the target is updated ``update_hz`` times a second, its speed and
    acceleration limited. The defaults are well inside what a UR10e's tool can do (1 m/s; the arm's joints
    reach about 3 rad/s) and above what the reference skill asks (≤ 0.2 m/s), so they bound the residual's
    and the shake's motion, not the skill's."""

    update_hz: float = Field(100.0, ge=10.0, le=1000.0)
    speed_m_s: float = Field(0.5, gt=0.0, le=2.0)
    accel_m_s2: float = Field(4.0, gt=0.0, le=50.0)
    angular_speed_rad_s: float = Field(2.0, gt=0.0, le=10.0)
    angular_accel_rad_s2: float = Field(20.0, gt=0.0, le=200.0)


class SceneConfig(StrictSpec):
    """Physical scene. Physics runs at 1 / timestep_s (500 Hz by default).

    ``contact_dims`` is MuJoCo's ``condim`` of every contact on the object and on the table: 6 resists
    sliding, twisting and rolling, 4 sliding and twisting, 3 sliding only. ``object_hull_vertices`` bounds
    the vertices of a superquadric's collision hull (MuJoCo's ``maxhullvert``; None: its full hull); a
    library object collides through convex parts already bounded when it was imported. Both cost physics
    time and may change grasps: ``bench/sim.py`` measures each against the defaults.

    ``object_density_kg_m3`` is drawn per episode (a number is a constant): the default spans packaged goods,
    300–1,000 kg/m³ (a cereal box to a can of food). ``object_friction`` acts between the object and the
    hand, ``table_friction`` between the object (or the hand) and the table.
    """

    hand: HandVariant = "shadow_hand"
    timestep_s: float = Field(0.002, ge=0.0001, le=0.01)
    contact_dims: Literal[3, 4, 6] = 4
    object_hull_vertices: int | None = Field(None, ge=4, le=10_000)
    object_density_kg_m3: Distribution = Uniform(low=300.0, high=1000.0)
    object_friction: float = Field(1.0, gt=0.0, le=3.0)
    table_friction: float = Field(0.8, gt=0.0, le=3.0)
    wrist_motion: WristMotionConfig = WristMotionConfig()

    @field_validator("object_density_kg_m3", mode="before")
    @classmethod
    def _number_is_constant(cls, value: object) -> object:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return {"kind": "constant", "value": float(value)}
        return value

    @model_validator(mode="after")
    def _density_in_range(self) -> SceneConfig:
        check_support("object_density_kg_m3", self.object_density_kg_m3, 0.0, 5000.0, low_open=True)
        return self


class RenderConfig(StrictSpec):
    """Camera images recorded per control step. Shadows are off by default: on the CPU they cost far more
    than the rest of a frame. ``multisamples`` is the anti-aliasing's samples per pixel (MuJoCo's
    ``offsamples``): a software rasterizer's cost grows with it (``bench/sim.py`` measures), and 0 draws
    hard edges."""

    enabled: bool = True
    width: int = Field(128, ge=16, le=1024)
    height: int = Field(128, ge=16, le=1024)
    cameras: tuple[CameraName, ...] = Field(("left",), min_length=1, max_length=len(CAMERA_NAMES), strict=False)
    shadows: bool = False
    multisamples: Literal[0, 2, 4, 8] = 4

    @model_validator(mode="after")
    def _known_cameras(self) -> RenderConfig:
        unknown = [c for c in self.cameras if c not in CAMERA_NAMES]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; available: {list(CAMERA_NAMES)}")
        repeated = sorted({c for c in self.cameras if self.cameras.count(c) > 1})
        if repeated:
            raise ValueError(f"camera(s) {repeated} named more than once; name each camera once")
        return self


class RandomizationConfig(StrictSpec):
    """Domain randomization. Each field is a distribution; a constant turns it off.

    Object position is relative to the table centre (metres), yaw in degrees; ``standing_prob`` is the
    chance an object stands on its a3 axis instead of lying on its side. Colour and texture draws pick
    from a palette / a set of procedural textures; light and camera jitters are offsets from nominal.
    """

    object_x_m: Distribution = Uniform(low=-0.03, high=0.03)
    object_y_m: Distribution = Uniform(low=-0.03, high=0.03)
    object_yaw_deg: Distribution = Uniform(low=-180.0, high=180.0)
    standing_prob: float = Field(0.0, ge=0.0, le=1.0)
    object_colour: bool = True
    object_texture: bool = True
    table_colour: bool = True
    light_intensity_scale: Distribution = Uniform(low=0.6, high=1.2)
    light_position_jitter_m: Distribution = Uniform(low=-0.3, high=0.3)
    camera_position_jitter_m: Distribution = Uniform(low=-0.02, high=0.02)
    camera_rotation_jitter_deg: Distribution = Uniform(low=-2.0, high=2.0)

    #: How far from the table centre an object may be placed, metres: the arm's reach over the table, and
    #: well inside its edge (``TABLE_HALF_SIZE_M``, 0.45 m) for any shape.
    OBJECT_OFFSET_MAX_M: ClassVar[float] = 0.2
    #: The largest light scale: brighter saturates the cameras.
    LIGHT_SCALE_MAX: ClassVar[float] = 5.0
    #: The largest light move (metres), camera move (metres) and camera turn (degrees) from nominal: beyond
    #: them the cameras no longer frame the table.
    LIGHT_OFFSET_MAX_M: ClassVar[float] = 2.0
    CAMERA_OFFSET_MAX_M: ClassVar[float] = 0.2
    CAMERA_ROTATION_MAX_DEG: ClassVar[float] = 20.0

    @model_validator(mode="after")
    def _in_range(self) -> RandomizationConfig:
        for name, bound in (
            ("object_x_m", self.OBJECT_OFFSET_MAX_M),
            ("object_y_m", self.OBJECT_OFFSET_MAX_M),
            ("light_position_jitter_m", self.LIGHT_OFFSET_MAX_M),
            ("camera_position_jitter_m", self.CAMERA_OFFSET_MAX_M),
            ("camera_rotation_jitter_deg", self.CAMERA_ROTATION_MAX_DEG),
        ):
            check_support(name, getattr(self, name), -bound, bound)
        check_support("light_intensity_scale", self.light_intensity_scale, 0.0, self.LIGHT_SCALE_MAX)
        return self

    @classmethod
    def off(cls) -> RandomizationConfig:
        """Nominal everything: object centred and unrotated, nominal colours, lights and camera."""
        zero = Constant(value=0.0)
        return cls(
            object_x_m=zero,
            object_y_m=zero,
            object_yaw_deg=zero,
            standing_prob=0.0,
            object_colour=False,
            object_texture=False,
            table_colour=False,
            light_intensity_scale=Constant(value=1.0),
            light_position_jitter_m=zero,
            camera_position_jitter_m=zero,
            camera_rotation_jitter_deg=zero,
        )


class ShakeConfig(StrictSpec):
    """The shake after the hold: the wrist circles in the vertical plane through its x axis (world frame),
    ``amplitude_m`` at ``frequency_hz`` for ``duration_s`` — briskly, as a robot carrying the object would
    move. An object held by a marginal pinch falls out or slips. Soft contacts can carry an object on the
    fingers sunk into it, which no real hand does: the hand may be at most ``max_penetration_m`` inside the
    object at any step of the shake (stiff contacts, the default, stay under 3 mm). Not recorded."""

    enabled: bool = True
    amplitude_m: float = Field(0.02, ge=0.0, le=0.1)
    frequency_hz: float = Field(2.0, gt=0.0, le=10.0)
    duration_s: float = Field(1.0, gt=0.0, le=5.0)
    max_penetration_m: float = Field(0.005, gt=0.0, le=0.05)


class SuccessConfig(StrictSpec):
    """The episode filter: lifted at least ``lift_height_m`` above its resting height and held for
    ``hold_s`` seconds, moving less than ``max_slip_m`` relative to the palm from the start of the lift to
    the end of the hold, and then through the shake (``shake``) still lifted and within ``max_slip_m``."""

    lift_height_m: float = Field(0.05, gt=0.0)
    hold_s: float = Field(0.5, ge=0.0)
    max_slip_m: float = Field(0.02, gt=0.0)
    shake: ShakeConfig = ShakeConfig()

    def hold_samples(self, control_hz: float) -> int:
        """Consecutive lifted samples (one per control step) that span ``hold_s``: both ends count."""
        return max(1, math.ceil(self.hold_s * control_hz - 1e-9) + 1)


class SimConfig(StrictSpec):
    """Everything one rollout needs besides the shape, the skill parameters, the seed and the policy."""

    scene: SceneConfig = SceneConfig()
    render: RenderConfig = RenderConfig()
    randomization: RandomizationConfig = RandomizationConfig()
    timing: SkillTiming = SkillTiming()
    success: SuccessConfig = SuccessConfig()

    @model_validator(mode="after")
    def _substeps_integral(self) -> SimConfig:
        ratio = 1.0 / (self.scene.timestep_s * self.timing.control_hz)
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"control_hz ({self.timing.control_hz}) must divide the physics rate "
                f"({1 / self.scene.timestep_s:g} Hz) into a whole number of substeps"
            )
        return self

    @model_validator(mode="after")
    def _filter_can_pass(self) -> SimConfig:
        # An impossible filter would burn every attempt and end as "no accepted episodes".
        if self.success.lift_height_m >= self.timing.lift_height_m:
            raise ValueError(
                f"success.lift_height_m ({self.success.lift_height_m} m) must be below the skill's lift "
                f"(timing.lift_height_m = {self.timing.lift_height_m} m)"
            )
        # Counted in control steps as the filter counts them: the steps whose commanded lift clears
        # success.lift_height_m, then the hold; an episode ends there (the shake is judged apart).
        timing = self.timing
        _, _, n_lift, n_hold = timing.phase_steps
        high = sum(timing.lift_fraction(t) * timing.lift_height_m >= self.success.lift_height_m for t in range(n_lift))
        needed = self.success.hold_samples(timing.control_hz)
        if high + n_hold < needed:
            raise ValueError(
                f"success.hold_s ({self.success.hold_s} s) needs {needed} control steps lifted above "
                f"success.lift_height_m, but the skill's lift and hold give {high + n_hold} at "
                f"{timing.control_hz:g} Hz: no episode could pass; shorten success.hold_s or lengthen "
                "timing.hold_s"
            )
        return self

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return round(1.0 / (self.scene.timestep_s * self.timing.control_hz))
