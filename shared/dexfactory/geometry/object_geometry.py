"""The settled object as the grasp planner and the contact prediction see it (world frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ObjectGeometry:
    """What the grasp planner needs to know of the settled object (world frame)."""

    centre: FloatArray  # metres
    rotation: FloatArray  # 3×3
    vertices: FloatArray  # mesh vertices in the world frame, (N, 3) metres

    def support(self, direction: FloatArray) -> float:
        """Extent of the object from its centre along a unit direction, metres."""
        return float(np.max((self.vertices - self.centre) @ direction))

    def long_horizontal_axis(self) -> FloatArray:
        """Unit horizontal direction of the object's largest horizontal extent (principal axis)."""
        xy = self.vertices[:, :2] - self.centre[:2]
        _, vecs = np.linalg.eigh(xy.T @ xy)
        axis = vecs[:, -1]
        return np.array([axis[0], axis[1], 0.0])
