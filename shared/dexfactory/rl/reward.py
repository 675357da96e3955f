"""The residual policy's reward r = r_dist + r_force + r_pick (DESIGN.md), each term separately testable.

Distances in metres, forces in newtons, heights in metres above the object's resting height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RewardWeights:
    """:param dist: weight of the mean fingertip-to-contact-point distance (per metre).
    :param force: reward for each fingertip whose contact force is in the stable band, averaged.
    :param force_band_n: the stable band of fingertip force magnitudes.
    :param pick: per-step bonus while the object is above ``pick_height_m``.
    :param success: bonus on the last step when the success filter accepts the episode.
    """

    dist: float = 2.0
    force: float = 0.2
    force_band_n: tuple[float, float] = (0.2, 20.0)
    pick: float = 1.0
    pick_height_m: float = 0.03
    success: float = 5.0


def r_dist(fingertips: FloatArray, contact_points: FloatArray, w: RewardWeights) -> float:
    """−w·mean‖fingertip − predicted contact point‖: larger (closer to 0) as the fingertips approach."""
    return -w.dist * float(np.mean(np.linalg.norm(fingertips - contact_points, axis=1)))


def r_force(forces: FloatArray, w: RewardWeights) -> float:
    """w · fraction of fingertips pressing on the object with a force inside the stable band."""
    magnitude = np.linalg.norm(forces, axis=1)
    low, high = w.force_band_n
    return w.force * float(np.mean((magnitude >= low) & (magnitude <= high)))


def r_pick(lift_m: float, w: RewardWeights) -> float:
    """w while the object is above the pick height, else 0."""
    return w.pick if lift_m >= w.pick_height_m else 0.0
