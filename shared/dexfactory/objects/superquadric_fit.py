"""A superquadric φ = (a1, a2, a3, ε1, ε2) and its pose fitted to surface points (a mesh's or a point cloud's).

Multi-start least squares in the manner of Solina & Bajcsy (1990), on the radial Euclidean distance of each
point to the surface (Jaklič, Leonardis & Solina 2000, §2.5), which unlike the raw inside–outside function
weighs every point by a distance in metres. The starts cover the three choices of which principal axis of
the points is the superquadric's z (its ε1 axis) and a boxy and a round exponent pair; the fit with the least
residual wins. A cloud seen from one side lacks its back half, so its starts also place the centre behind the
visible surface, along the side the normals face away from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dexfactory.geometry.superquadric import EPS_MAX, SEMI_AXIS_MAX_M, SEMI_AXIS_MIN_M, ShapeParams

FloatArray = NDArray[np.float64]

#: Exponents are fitted within [EPS_MIN, EPS_MAX]: below 0.1 the surface is a box to within noise, and the
#: inside–outside function's powers overflow.
EPS_MIN = 0.1
#: Fewer points than this cannot pin 11 parameters down against noise.
MIN_POINTS = 50
#: Points used in the optimisation (a random subset of larger clouds: the fit's cost grows with it).
MAX_FIT_POINTS = 2000
_EPS_STARTS = ((1.0, 1.0), (0.3, 0.3))


class FitError(ValueError):
    """The points cannot be fitted (too few, not finite, degenerate); the message says what was measured."""


@dataclass(frozen=True)
class SuperquadricFit:
    """A fitted superquadric: its shape, where it sits and how well it fits.

    :param shape: φ in metres (semi-axes) and unitless exponents.
    :param rotation: 3×3, columns the superquadric's x, y, z axes in the points' frame.
    :param centre: its centre in the points' frame, metres.
    :param rms_error_m: root-mean-square radial distance of the points to the fitted surface, metres.
    :param points: how many points the fit used.
    """

    shape: ShapeParams
    rotation: FloatArray
    centre: FloatArray
    rms_error_m: float
    points: int

    def to_frame(self, points: FloatArray) -> FloatArray:
        """Points of the cloud's frame in the superquadric's frame."""
        result: FloatArray = (np.asarray(points, float) - self.centre) @ self.rotation
        return result

    def to_dict(self) -> dict[str, Any]:
        return {
            "shape": self.shape.to_dict(),
            "rotation": self.rotation.round(6).tolist(),
            "centre_m": self.centre.round(6).tolist(),
            "rms_error_m": round(self.rms_error_m, 6),
            "points": self.points,
        }


def radial_distance(shape: tuple[FloatArray, float, float], local: FloatArray) -> FloatArray:
    """Radial Euclidean distance (metres) of points in the superquadric's frame to its surface, signed
    (> 0 outside): |p| (1 − F^(−ε1/2)), F the inside–outside function (1 on the surface)."""
    axes, e1, e2 = shape
    x, y, z = (np.abs(local[:, i]) / axes[i] + 1e-12 for i in range(3))
    xy = np.exp(np.log(np.exp(np.log(x) * 2.0 / e2) + np.exp(np.log(y) * 2.0 / e2)) * (e2 / e1))
    F = xy + np.exp(np.log(z) * 2.0 / e1)
    result: FloatArray = np.linalg.norm(local, axis=1) * (1.0 - F ** (-e1 / 2.0))
    return result


def _unpack(x: FloatArray) -> tuple[FloatArray, float, float, FloatArray, FloatArray]:
    axes = np.exp(x[0:3])
    return axes, float(x[3]), float(x[4]), x[5:8], Rotation.from_rotvec(x[8:11]).as_matrix()


def _residuals(x: FloatArray, points: FloatArray) -> FloatArray:
    axes, e1, e2, centre, R = _unpack(x)
    return radial_distance((axes, e1, e2), (points - centre) @ R)


def _starts(points: FloatArray, normals: FloatArray | None) -> list[FloatArray]:
    centroid = points.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((points - centroid).T))
    starts: list[FloatArray] = []
    for z_index in range(3):
        others = [i for i in range(3) if i != z_index]
        R = np.stack([vecs[:, others[0]], vecs[:, others[1]], vecs[:, z_index]], axis=1)
        if np.linalg.det(R) < 0:
            R[:, 0] = -R[:, 0]
        local = (points - centroid) @ R
        lo, hi = local.min(axis=0), local.max(axis=0)
        half = np.clip((hi - lo) / 2.0, SEMI_AXIS_MIN_M * 1.01, SEMI_AXIS_MAX_M)
        centres = [centroid + R @ ((lo + hi) / 2.0)]
        if normals is not None:
            # A one-sided view: the hidden half lies opposite the mean normal; push the centre back along it
            # until the box's extent along that direction is doubled.
            mean_normal = normals.mean(axis=0)
            norm = float(np.linalg.norm(mean_normal))
            if norm > 0.3:
                direction = mean_normal / norm
                depth = float(np.ptp(points @ direction))
                centres.append(centres[0] - direction * depth / 2.0)
        for centre in centres:
            for e1, e2 in _EPS_STARTS:
                rotvec = Rotation.from_matrix(R).as_rotvec()
                starts.append(np.concatenate([np.log(half), [e1, e2], centre, rotvec]))
    return starts


def fit_superquadric(
    points: FloatArray,
    normals: FloatArray | None = None,
    *,
    viewpoint: FloatArray | None = None,
    seed: int = 0,
    max_points: int = MAX_FIT_POINTS,
) -> SuperquadricFit:
    """The superquadric that best fits ``points`` (N×3, metres): the least radial residual over all starts.

    :param normals: the points' outward normals (N×3), when known: they let a one-sided view's starts place
        the hidden back of the object.
    :param viewpoint: where a one-sided view was seen from (a camera's position), when the normals are not
        known: it tells the starts the same.
    :param seed: the subset of a large cloud that is fitted; a fixed seed gives the same fit.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise FitError(f"points must be an N×3 array, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise FitError(f"{int(np.sum(~np.isfinite(points).all(axis=1)))} points are not finite (NaN or inf)")
    if len(points) < MIN_POINTS:
        raise FitError(f"{len(points)} points are too few to fit a superquadric (at least {MIN_POINTS})")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != points.shape:
            raise FitError(f"normals must match the points' shape {points.shape}, got {normals.shape}")
    if normals is None and viewpoint is not None:
        toward = np.asarray(viewpoint, dtype=np.float64) - points
        normals = toward / np.linalg.norm(toward, axis=1, keepdims=True)
    if len(points) > max_points:
        subset = np.random.default_rng(seed).choice(len(points), max_points, replace=False)
        points = points[subset]
        normals = normals[subset] if normals is not None else None
    spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if spread[1] < 1e-4 * np.sqrt(len(points)):
        raise FitError("the points lie on a line (no extent across it): nothing to fit a solid to")

    log_min, log_max = np.log(SEMI_AXIS_MIN_M * 1.001), np.log(SEMI_AXIS_MAX_M)
    lower = np.array([log_min] * 3 + [EPS_MIN] * 2 + [-np.inf] * 3 + [-np.inf] * 3)
    upper = np.array([log_max] * 3 + [EPS_MAX] * 2 + [np.inf] * 3 + [np.inf] * 3)
    best: tuple[float, FloatArray] | None = None
    for x0 in _starts(points, normals):
        x0 = np.clip(x0, lower + 1e-9, upper - 1e-9)
        result = least_squares(_residuals, x0, args=(points,), bounds=(lower, upper), x_scale="jac", max_nfev=200)
        cost = float(np.mean(result.fun**2))
        if best is None or cost < best[0]:
            best = (cost, result.x)
    assert best is not None
    axes, e1, e2, centre, R = _unpack(best[1])
    shape = ShapeParams(a1=float(axes[0]), a2=float(axes[1]), a3=float(axes[2]), eps1=e1, eps2=e2)
    return SuperquadricFit(
        shape=shape, rotation=R, centre=centre, rms_error_m=float(np.sqrt(best[0])), points=len(points)
    )
