"""The grasp skill a_t = f_grasp(s_t, z, o) = ξ_t(z, o) + π_θ(s_t).

The residual policy π_θ sees the privileged state and outputs a normalised action in [−1, 1]^k; the skill
scales it into bounded displacements of the wrist position, the wrist rotation and the finger targets.
No policy means the zero residual: the reference skill alone.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from dexfactory.geometry.transforms import matrix_from_rotvec
from dexfactory.skill.params import ResidualBounds
from dexfactory.skill.reference_trajectory import HandPose

FloatArray = NDArray[np.float64]


class ResidualPolicy(Protocol):
    """Anything that maps the privileged state to a normalised residual in [−1, 1]^k."""

    def residual(self, privileged_state: NDArray[np.float32]) -> NDArray[np.float32]: ...


def apply_residual(reference: HandPose, action: FloatArray, bounds: ResidualBounds) -> HandPose:
    """ξ_t ⊕ Δ: the reference pose displaced by a normalised residual action (clipped to [−1, 1])."""
    n_q = reference.q.shape[0]
    delta = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * bounds.scale(n_q)
    R = reference.R @ matrix_from_rotvec(delta[3:6])
    return HandPose(R=R, p=reference.p + delta[:3], q=reference.q + delta[6:])


class GraspSkill:
    """f_grasp: the reference trajectory plus an optional residual policy (``GraspTask.command`` adds them)."""

    def __init__(self, policy: ResidualPolicy | None = None, bounds: ResidualBounds | None = None) -> None:
        self.policy = policy
        self.bounds = bounds or ResidualBounds()
        # A policy trained with the shape in its observation says so (``SB3ResidualPolicy.observes_shape``).
        self.observes_shape = bool(getattr(policy, "observes_shape", False))

    def residual(self, policy_input: NDArray[np.float32] | None) -> FloatArray | None:
        """π_θ(s_t) as applied, clipped to [−1, 1]^k; None without a policy (the reference skill alone)."""
        if self.policy is None or policy_input is None:
            return None
        action = np.asarray(self.policy.residual(policy_input), dtype=np.float64).reshape(-1)
        return np.clip(action, -1.0, 1.0)
