"""Superquadric objects: parameters, implicit surface, mesh, mass properties, surface samples.

The surface is F(x, y, z) = ((|x/a1|^(2/ε2) + |y/a2|^(2/ε2))^(ε2/ε1) + |z/a3|^(2/ε1)) − 1 = 0
(Barr 1981; Jaklič, Leonardis & Solina, "Segmentation and Recovery of Superquadrics", 2000).
a1, a2, a3 are semi-axes in metres; ε1 shapes the z profile, ε2 the xy cross-section. For 0 < ε ≤ 2 the
solid is convex, so MuJoCo's convex-hull collision of the mesh is exact.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.special import beta

FloatArray = NDArray[np.float64]

#: Largest semi-axis, metres: a larger one is almost surely a length in centimetres or millimetres.
SEMI_AXIS_MAX_M = 1.0
#: A semi-axis must be longer than this, metres: smaller objects are below any hand's pinch, and at
#: 0.1 mm MuJoCo refuses to compile the object (its mass and inertia underflow).
SEMI_AXIS_MIN_M = 0.005
#: Largest exponent ε for which the superquadric is convex.
EPS_MAX = 2.0
#: Mesh resolution: rings from pole to pole and vertices around each ring (≈1100 vertices).
MESH_RINGS = 32
MESH_SEGMENTS = 34


class ShapeParamsError(ValueError):
    """An invalid superquadric parameter; the message names the field and the allowed range."""


def _signed_pow(base: FloatArray, exponent: float) -> FloatArray:
    return np.sign(base) * np.abs(base) ** exponent


@dataclass(frozen=True)
class ShapeParams:
    """Superquadric shape φ = (a1, a2, a3, ε1, ε2).

    :param a1: semi-axis along the object's x, metres (> ``SEMI_AXIS_MIN_M``, 5 mm).
    :param a2: semi-axis along y, metres (> 5 mm).
    :param a3: semi-axis along z, metres (> 5 mm); the reference distribution makes this the long axis.
    :param eps1: exponent of the z profile, 0 < ε1 ≤ 2 (→0 boxy, 1 round, 2 pointed).
    :param eps2: exponent of the xy cross-section, 0 < ε2 ≤ 2.
    """

    #: Each field's allowed range (low, high], the lower bound excluded: semi-axes in metres, exponents unitless.
    BOUNDS: ClassVar[Mapping[str, tuple[float, float]]] = {
        "a1": (SEMI_AXIS_MIN_M, SEMI_AXIS_MAX_M),
        "a2": (SEMI_AXIS_MIN_M, SEMI_AXIS_MAX_M),
        "a3": (SEMI_AXIS_MIN_M, SEMI_AXIS_MAX_M),
        "eps1": (0.0, EPS_MAX),
        "eps2": (0.0, EPS_MAX),
    }

    a1: float
    a2: float
    a3: float
    eps1: float
    eps2: float

    def __post_init__(self) -> None:
        for name in ("a1", "a2", "a3"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= SEMI_AXIS_MIN_M:
                raise ShapeParamsError(
                    f"ShapeParams.{name} must be a finite semi-axis length in metres > {SEMI_AXIS_MIN_M:g} "
                    f"(5 mm), got {value!r}"
                )
            if value > SEMI_AXIS_MAX_M:
                raise ShapeParamsError(
                    f"ShapeParams.{name} = {value!r} m is larger than {SEMI_AXIS_MAX_M:g} m; semi-axes are in metres "
                    "(the reference objects are 0.02–0.10 m)"
                )
        for name in ("eps1", "eps2"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or not 0 < value <= EPS_MAX:
                raise ShapeParamsError(
                    f"ShapeParams.{name} must be in (0, {EPS_MAX:g}] (0 boxy, 1 ellipsoidal, 2 diamond), got {value!r}"
                )
        # Normalise to plain floats so equal shapes hash and serialise identically.
        for name in ("a1", "a2", "a3", "eps1", "eps2"):
            object.__setattr__(self, name, float(getattr(self, name)))

    # ------------------------------------------------------------------ surface
    @property
    def semi_axes(self) -> FloatArray:
        """(a1, a2, a3) in metres."""
        return np.array([self.a1, self.a2, self.a3])

    def implicit(self, points: FloatArray) -> FloatArray:
        """F at points (N, 3) in the object frame, metres: < 0 inside, 0 on the surface, > 0 outside."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        x, y, z = (np.abs(p[:, i]) / self.semi_axes[i] for i in range(3))
        xy = (x ** (2.0 / self.eps2) + y ** (2.0 / self.eps2)) ** (self.eps2 / self.eps1)
        result: FloatArray = xy + z ** (2.0 / self.eps1) - 1.0
        return result

    def surface(self, eta: FloatArray, omega: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Surface points and outward unit normals at latitude η ∈ [−π/2, π/2], longitude ω (radians).

        Uses the signed-power parametric form; the normal is the parametric dual form
        n ∝ (cos^(2−ε1)η cos^(2−ε2)ω / a1, cos^(2−ε1)η sin^(2−ε2)ω / a2, sin^(2−ε1)η / a3).
        """
        eta, omega = np.broadcast_arrays(np.asarray(eta, float), np.asarray(omega, float))
        ce, se, cw, sw = np.cos(eta), np.sin(eta), np.cos(omega), np.sin(omega)
        e1, e2 = self.eps1, self.eps2
        points = np.stack(
            [
                self.a1 * _signed_pow(ce, e1) * _signed_pow(cw, e2),
                self.a2 * _signed_pow(ce, e1) * _signed_pow(sw, e2),
                self.a3 * _signed_pow(se, e1),
            ],
            axis=-1,
        )
        normals = np.stack(
            [
                _signed_pow(ce, 2 - e1) * _signed_pow(cw, 2 - e2) / self.a1,
                _signed_pow(ce, 2 - e1) * _signed_pow(sw, 2 - e2) / self.a2,
                _signed_pow(se, 2 - e1) / self.a3,
            ],
            axis=-1,
        )
        norm = np.linalg.norm(normals, axis=-1, keepdims=True)
        normals = normals / np.where(norm > 0, norm, 1.0)
        return points, normals

    def sample_surface(self, n: int, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """n surface points and normals (object frame), parameters drawn uniformly (not area-uniform)."""
        eta = np.arcsin(rng.uniform(-1.0, 1.0, n))
        omega = rng.uniform(-np.pi, np.pi, n)
        return self.surface(eta, omega)

    def ray_surface(self, origin: FloatArray, direction: FloatArray, max_range_m: float = 1.0) -> FloatArray:
        """First surface point along the ray origin + t·direction (object frame, metres).

        Bisection on F along the ray between the last outside sample and the first inside one; raises
        ValueError when the ray misses the object.
        """
        origin = np.asarray(origin, float)
        d = np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        ts = np.linspace(0.0, max_range_m, 2001)
        values = self.implicit(origin[None, :] + ts[:, None] * d[None, :])
        inside = np.nonzero(values <= 0.0)[0]
        if inside.size == 0 or inside[0] == 0:
            raise ValueError("ray does not enter the superquadric from outside")
        lo, hi = ts[inside[0] - 1], ts[inside[0]]
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if self.implicit((origin + mid * d)[None, :])[0] > 0:
                lo = mid
            else:
                hi = mid
        result: FloatArray = origin + hi * d
        return result

    # ------------------------------------------------------------------ mesh and mass
    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        """Watertight triangle mesh (metres) from the parametric form: rings of latitude plus two poles."""
        eta = np.linspace(-np.pi / 2, np.pi / 2, MESH_RINGS + 2)[1:-1]
        omega = np.linspace(-np.pi, np.pi, MESH_SEGMENTS, endpoint=False)
        ring_points, _ = self.surface(eta[:, None], omega[None, :])
        vertices = np.concatenate([[[0.0, 0.0, -self.a3]], ring_points.reshape(-1, 3), [[0.0, 0.0, self.a3]]], axis=0)
        s = MESH_SEGMENTS
        faces: list[tuple[int, int, int]] = []
        bottom, top = 0, len(vertices) - 1
        for j in range(s):
            faces.append((bottom, 1 + (j + 1) % s, 1 + j))
        for i in range(MESH_RINGS - 1):
            for j in range(s):
                a = 1 + i * s + j
                b = 1 + i * s + (j + 1) % s
                c = 1 + (i + 1) * s + j
                d = 1 + (i + 1) * s + (j + 1) % s
                faces.extend([(a, b, d), (a, d, c)])
        last = 1 + (MESH_RINGS - 1) * s
        for j in range(s):
            faces.append((top, last + j, last + (j + 1) % s))
        return trimesh.Trimesh(vertices=vertices, faces=np.asarray(faces), process=False)

    @property
    def volume_analytic_m3(self) -> float:
        """Exact volume, m³: 2 a1 a2 a3 ε1 ε2 B(ε1/2 + 1, ε1) B(ε2/2, ε2/2) (Jaklič et al. 2000)."""
        e1, e2 = self.eps1, self.eps2
        return float(2 * self.a1 * self.a2 * self.a3 * e1 * e2 * beta(e1 / 2 + 1, e1) * beta(e2 / 2, e2 / 2))

    @property
    def volume_m3(self) -> float:
        """Volume of the simulated mesh, m³ (what MuJoCo integrates for the mass)."""
        return float(self.mesh.volume)

    def inertia(self, density_kg_m3: float) -> tuple[float, FloatArray]:
        """Mass (kg) and inertia tensor about the centre (kg·m², 3×3) of the solid mesh at this density."""
        mesh = self.mesh.copy()
        mesh.density = density_kg_m3
        return float(mesh.mass), np.asarray(mesh.moment_inertia, dtype=np.float64)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    def short_label(self) -> str:
        return (
            f"a=({self.a1 * 100:.1f},{self.a2 * 100:.1f},{self.a3 * 100:.1f})cm eps=({self.eps1:.2f},{self.eps2:.2f})"
        )
