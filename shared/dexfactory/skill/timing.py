"""The reference skill's timing: how long each phase of a grasp lasts."""

from __future__ import annotations

from pydantic import Field

from dexfactory.strict_spec import StrictSpec


class SkillTiming(StrictSpec):
    """Phases of the reference grasp skill, seconds, and the lift height in metres."""

    control_hz: float = Field(10.0, ge=1.0, le=100.0)
    approach_s: float = Field(1.5, gt=0.0, le=10.0)
    close_s: float = Field(1.0, gt=0.0, le=10.0)
    lift_s: float = Field(1.0, gt=0.0, le=10.0)
    hold_s: float = Field(0.8, ge=0.0, le=10.0)
    lift_height_m: float = Field(0.12, gt=0.0, le=0.5)

    @property
    def phase_steps(self) -> tuple[int, int, int, int]:
        """Control steps of the approach, close, lift and hold (the moving phases take at least one)."""
        hz = self.control_hz
        n_app, n_close, n_lift = (max(1, round(x * hz)) for x in (self.approach_s, self.close_s, self.lift_s))
        return n_app, n_close, n_lift, round(self.hold_s * hz)

    def lift_fraction(self, t: int) -> float:
        """The fraction of ``lift_height_m`` reached after lift step ``t`` (0-based; 1 from the last on).
        Smoothstep: the hand should not jerk the grasped object at lift-off."""
        s = min(1.0, (t + 1) / self.phase_steps[2])
        return s * s * (3 - 2 * s)
