"""Visual domains for closed-loop evaluation: what the cameras see (camera pose, lights, table, object
texture, shadows, image noise) and how the object pose varies per trial.

A domain is plain data (pydantic, no simulator), so the API validates one without importing MuJoCo. Two
presets: ``generation`` is the jobs' own randomization (``RandomizationConfig()`` defaults), and ``heldout``
is one fixed domain outside that randomization — a stand-in for the real lab: a camera moved further than the
generation jitter (±2 cm, ±2°), brighter and displaced lights (generation: ×0.6–1.2, ±0.3 m), a plain
saturated table (generation: always the wood texture, saturation ≤ 0.5), plain objects and sensor noise.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from dexfactory.config import RandomizationConfig

Vec3 = tuple[float, float, float]
DomainName = Literal["generation", "heldout"]


class VisualDomain(BaseModel):
    """One visual domain. A field left ``None`` takes the value the randomization drew for the trial; a
    value fixes it for every trial.

    :param randomization: the per-trial draws (object position and yaw always come from here).
    :param camera_offset_m: every camera moved by this much from the nominal rig, world frame, metres.
    :param camera_rotation_deg: every camera turned by these x, y, z angles (degrees) from nominal.
    :param light_intensity_scale: diffuse light intensity relative to nominal.
    :param light_offset_m: the key light moved by this much from nominal, metres.
    :param table_rgb: the table's colour, each channel in [0, 1].
    :param table_texture: "wood" (the generation table) or "plain".
    :param object_texture: "plain", "checker" or "noise" (the object's colour is always the evaluated object's).
    :param shadows: render shadows and reflections (about 30× the rendering cost on a CPU).
    :param image_noise_std: standard deviation of Gaussian pixel noise added to every frame, in 0–255 units.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    randomization: RandomizationConfig = RandomizationConfig()
    camera_offset_m: Vec3 | None = None
    camera_rotation_deg: Vec3 | None = None
    light_intensity_scale: float | None = Field(None, gt=0.0, le=RandomizationConfig.LIGHT_SCALE_MAX)
    light_offset_m: Vec3 | None = None
    table_rgb: tuple[float, float, float] | None = None
    table_texture: Literal["wood", "plain"] | None = None
    object_texture: Literal["plain", "checker", "noise"] | None = None
    shadows: bool = False
    image_noise_std: float = Field(0.0, ge=0.0, le=64.0)

    @model_validator(mode="after")
    def _bounded(self) -> VisualDomain:
        """Bound the fixed values: cameras within 20 cm / 20° of the rig, colours in [0, 1]."""
        for name, vec, bound in (
            ("camera_offset_m", self.camera_offset_m, RandomizationConfig.CAMERA_OFFSET_MAX_M),
            ("camera_rotation_deg", self.camera_rotation_deg, RandomizationConfig.CAMERA_ROTATION_MAX_DEG),
            ("light_offset_m", self.light_offset_m, RandomizationConfig.LIGHT_OFFSET_MAX_M),
        ):
            if vec is not None and any(abs(v) > bound for v in vec):
                raise ValueError(f"{name}: each component within ±{bound:g}, got {list(vec)}")
        if self.table_rgb is not None and any(not 0.0 <= c <= 1.0 for c in self.table_rgb):
            raise ValueError(f"table_rgb: each channel in [0, 1], got {list(self.table_rgb)}")
        return self


def _pose_only() -> RandomizationConfig:
    """The generation randomization of the object's pose, with every appearance draw at nominal."""
    generation = RandomizationConfig()
    return RandomizationConfig.off().model_copy(
        update={
            "object_x_m": generation.object_x_m,
            "object_y_m": generation.object_y_m,
            "object_yaw_deg": generation.object_yaw_deg,
            "standing_prob": generation.standing_prob,
        }
    )


#: The jobs' randomization, as generated data saw it.
GENERATION = VisualDomain()

#: A fixed domain outside the generation ranges: the stand-in for the real lab.
HELDOUT = VisualDomain(
    randomization=_pose_only(),
    camera_offset_m=(0.035, -0.03, 0.025),
    camera_rotation_deg=(3.0, -2.5, 3.5),
    light_intensity_scale=1.4,
    light_offset_m=(0.45, -0.4, 0.1),
    table_rgb=(0.16, 0.3, 0.55),
    table_texture="plain",
    object_texture="plain",
    shadows=False,
    image_noise_std=6.0,
)

PRESETS: dict[str, VisualDomain] = {"generation": GENERATION, "heldout": HELDOUT}


def resolve_domain(domain: DomainName | VisualDomain) -> VisualDomain:
    """The full spec of a preset name (a full spec is its own)."""
    return PRESETS[domain] if isinstance(domain, str) else domain


__all__ = ["GENERATION", "HELDOUT", "PRESETS", "DomainName", "VisualDomain", "resolve_domain"]
