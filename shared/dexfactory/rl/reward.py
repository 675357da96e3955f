"""The residual policy's reward r = r_dist + r_force + r_pick (DESIGN.md) + r_smooth, each term separately
testable.

Distances in metres, forces in newtons, heights in metres above the object's resting height. The weights
are ``TrainingSpec.reward``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dexfactory.rl.spec import RewardWeights
from dexfactory.sim.grasp_task import GraspMeasurement

FloatArray = NDArray[np.float64]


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


def r_success(success: bool, w: RewardWeights) -> float:
    """The bonus when the success filter accepts the episode (paid on its last step), else 0."""
    return w.success * success


def r_smooth(action: FloatArray, previous_action: FloatArray, w: RewardWeights) -> float:
    """−w · mean squared change of the normalised residual between two control steps."""
    return -w.action_rate * float(np.mean(np.square(np.asarray(action) - np.asarray(previous_action))))


def reward_terms(
    m: GraspMeasurement,
    success: bool | None,
    w: RewardWeights,
    action: FloatArray | None = None,
    previous_action: FloatArray | None = None,
) -> dict[str, float]:
    """The reward's terms after one control step; r is their sum.

    :param m: the task's measurement after the step.
    :param success: the success filter's verdict on the last step of an episode, None before it. Its bonus
        is part of r_pick: the pick reward for an object that stays up.
    :param action: the normalised residual of this step (clipped to [−1, 1]) and ``previous_action`` the
        one before it (zeros on the first step), for r_smooth; None leaves r_smooth out.
    """
    pick = r_pick(m.lift_m, w)
    if success is not None:
        pick += r_success(success, w)
    return {
        "r_dist": r_dist(m.fingertips_m, m.contact_points_m, w),
        "r_force": r_force(m.contact_force_n, w),
        "r_pick": pick,
        **(
            {}
            if action is None
            else {
                "r_smooth": r_smooth(action, np.zeros_like(action) if previous_action is None else previous_action, w)
            }
        ),
    }
