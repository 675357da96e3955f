"""Rigid transforms. Quaternions are MuJoCo's (w, x, y, z); rotation vectors are axis·angle in radians."""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

FloatArray = NDArray[np.float64]


def quat_from_matrix(R: FloatArray) -> FloatArray:
    # MuJoCo's C routine: this runs every control step, and scipy's is ~20x slower per call.
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q


def matrix_from_quat(q: FloatArray) -> FloatArray:
    w, x, y, z = q
    result: FloatArray = Rotation.from_quat([x, y, z, w]).as_matrix()
    return result


def rotvec_from_matrix(R: FloatArray) -> FloatArray:
    v = np.empty(3)
    mujoco.mju_quat2Vel(v, quat_from_matrix(R), 1.0)
    return v


def matrix_from_rotvec(v: FloatArray) -> FloatArray:
    result: FloatArray = Rotation.from_rotvec(v).as_matrix()
    return result


def rot_z(angle_rad: float) -> FloatArray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle_rad: float) -> FloatArray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> FloatArray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def slerp_matrix(R0: FloatArray, R1: FloatArray, fraction: float) -> FloatArray:
    """Rotation a ``fraction`` ∈ [0, 1] of the way from R0 to R1 along the shortest arc."""
    delta = Rotation.from_matrix(R0.T @ R1).as_rotvec()
    result: FloatArray = R0 @ Rotation.from_rotvec(fraction * delta).as_matrix()
    return result


def look_at(eye: FloatArray, target: FloatArray, up: FloatArray | None = None) -> FloatArray:
    """Rotation of a MuJoCo camera at ``eye`` looking at ``target`` (cameras look along their −z, y up)."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up)
    right = right / np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    return np.stack([right, cam_up, -forward], axis=1)
