"""Skill parameters z (how the grasp approaches the object) and the bounds of the residual on top of it."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from dexfactory.strict_spec import StrictSpec


class SkillParamsError(ValueError):
    """An invalid skill parameter; the message names the field and the allowed range."""


@dataclass(frozen=True)
class SkillParams:
    """z = approach direction and stand-off.

    :param elevation_deg: angle of the approach direction above the table plane, degrees in [10, 90];
        90 is straight down. The seed uses 80 ± 10.
    :param azimuth_deg: heading of the approach direction around the vertical, degrees in [-360, 360].
    :param standoff_m: distance of the pre-grasp pose x0 from the grasp pose xg along the approach, metres.
    """

    #: Each field's allowed range [low, high], both bounds included.
    BOUNDS: ClassVar[Mapping[str, tuple[float, float]]] = {
        "elevation_deg": (10.0, 90.0),
        "azimuth_deg": (-360.0, 360.0),
        "standoff_m": (0.03, 0.5),
    }

    elevation_deg: float = 80.0
    azimuth_deg: float = 0.0
    standoff_m: float = 0.12

    def __post_init__(self) -> None:
        for name, (low, high) in self.BOUNDS.items():
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or not low <= value <= high:
                raise SkillParamsError(f"SkillParams.{name} must be in [{low:g}, {high:g}], got {value!r}")
            object.__setattr__(self, name, float(value))

    @property
    def approach_from(self) -> NDArray[np.float64]:
        """Unit vector from the object toward the hand's pre-grasp position (world frame)."""
        el, az = math.radians(self.elevation_deg), math.radians(self.azimuth_deg)
        return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


class ResidualBounds(StrictSpec):
    """Largest residual per component: wrist position (m), wrist rotation (rad, rotation vector in the
    wrist frame), finger actuator targets (rad)."""

    wrist_position_m: float = Field(0.02, ge=0.0, le=0.1)
    wrist_rotation_rad: float = Field(0.2, ge=0.0, le=1.0)
    finger_rad: float = Field(0.3, ge=0.0, le=1.5)

    def action_size(self, n_finger_actuators: int) -> int:
        return 6 + n_finger_actuators

    def scale(self, n_finger_actuators: int) -> NDArray[np.float64]:
        return np.concatenate([
            np.full(3, self.wrist_position_m), np.full(3, self.wrist_rotation_rad),
            np.full(n_finger_actuators, self.finger_rad),
        ])  # fmt: skip
