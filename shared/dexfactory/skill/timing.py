"""The reference skill's timing: how long each phase of a grasp lasts."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class SkillTiming(BaseModel):
    """Phases of the reference grasp skill, seconds, and the lift height in metres."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)

    control_hz: float = Field(10.0, ge=1.0, le=100.0)
    approach_s: float = Field(1.5, gt=0.0, le=10.0)
    close_s: float = Field(1.0, gt=0.0, le=10.0)
    lift_s: float = Field(1.0, gt=0.0, le=10.0)
    hold_s: float = Field(0.8, ge=0.0, le=10.0)
    lift_height_m: float = Field(0.12, gt=0.0, le=0.5)
