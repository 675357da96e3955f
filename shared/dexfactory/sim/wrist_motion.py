"""The arm's motion of the wrist target between control commands: smooth, speed- and acceleration-limited.

A control step commands a wrist pose once per 0.1 s. Jumping the mocap target there at once is an impulse a
real arm (the seed's UR10e) cannot make, and a residual that swings its output between steps would be
rewarded for it. So within each control step the target moves toward the command in small updates
(``WristMotionConfig.update_hz``), its linear and angular velocity limited in magnitude and in change per
second — a second-order rate limiter that brakes in time to stop at the command when the limits allow
reaching it within the step, and otherwise arrives later. Units: metres, radians, seconds.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from dexfactory.config import WristMotionConfig
from dexfactory.geometry.transforms import matrix_from_rotvec, rotvec_from_matrix

FloatArray = NDArray[np.float64]


def limited_velocity(
    error: FloatArray, velocity: FloatArray, time_left_s: float, dt_s: float, max_speed: float, max_accel: float
) -> FloatArray:
    """The velocity for the next ``dt_s``: toward closing ``error`` by the end of ``time_left_s``, no faster
    than ``max_speed``, slow enough to stop at the target under ``max_accel``, and changed from ``velocity``
    by at most ``max_accel · dt_s``. Its magnitude never exceeds ``max_speed`` when ``velocity``'s does not."""
    distance = float(np.linalg.norm(error))
    if distance < 1e-12:
        wanted = np.zeros_like(error)
    else:
        speed = min(max_speed, distance / max(time_left_s, dt_s), math.sqrt(2.0 * max_accel * distance))
        wanted = error * (speed / distance)
    change = wanted - velocity
    norm = float(np.linalg.norm(change))
    step = max_accel * dt_s
    result: FloatArray = wanted if norm <= step else velocity + change * (step / norm)
    return result


class WristMotion:
    """The wrist target's pose and velocity, advanced toward each commanded pose under the arm's limits."""

    def __init__(self, config: WristMotionConfig) -> None:
        self.config = config
        self.R = np.eye(3)
        self.p = np.zeros(3)
        self.velocity_m_s = np.zeros(3)
        self.angular_velocity_rad_s = np.zeros(3)  # world frame

    def reset(self, R: FloatArray, p: FloatArray) -> None:
        """Put the target at a pose, at rest."""
        self.R, self.p = np.array(R, dtype=np.float64), np.array(p, dtype=np.float64)
        self.velocity_m_s = np.zeros(3)
        self.angular_velocity_rad_s = np.zeros(3)

    def advance(self, R_goal: FloatArray, p_goal: FloatArray, dt_s: float, time_left_s: float) -> None:
        """Move the target for ``dt_s`` toward the goal, which it should reach ``time_left_s`` from now."""
        c = self.config
        self.velocity_m_s = limited_velocity(
            p_goal - self.p, self.velocity_m_s, time_left_s, dt_s, c.speed_m_s, c.accel_m_s2
        )
        self.p = self.p + self.velocity_m_s * dt_s
        rotation_error = rotvec_from_matrix(R_goal @ self.R.T)  # world frame
        self.angular_velocity_rad_s = limited_velocity(
            rotation_error,
            self.angular_velocity_rad_s,
            time_left_s,
            dt_s,
            c.angular_speed_rad_s,
            c.angular_accel_rad_s2,
        )
        self.R = matrix_from_rotvec(self.angular_velocity_rad_s * dt_s) @ self.R
