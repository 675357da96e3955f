"""Typed one-dimensional distributions and the seed's p(z) and p(φ).

Each field of the skill parameters z and the shape φ has its own distribution, chosen by a ``kind``
discriminator so job specs read as JSON: ``{"kind": "uniform", "low": 70, "high": 90}``. ``kind`` may be left out:
the fields tell (``value``: constant, ``values``: choice, ``mean``/``std``: normal, ``low``/``high``: uniform),
as the schema says (each kind has its own required fields and no others, so one body matches one kind).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Discriminator, Field, Tag, model_validator

from dexfactory.geometry.superquadric import EPS_MAX, ShapeParams
from dexfactory.runs import ids, run_id_pattern
from dexfactory.skill.params import SkillParams
from dexfactory.strict_spec import StrictSpec

#: Most values (and weights) one ``Choice`` may list: bounds the size of one request.
MAX_CHOICES = 1_000
#: Smallest exponent of the seed's shape distribution (ε ~ U[ε_min, 2]); below ≈0.1 the meshes are boxes.
EPS_MIN = 0.1


class Constant(StrictSpec):
    """Always ``value``."""

    kind: Literal["constant"] = "constant"
    value: float

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        return np.full(n, self.value)

    @property
    def support(self) -> tuple[float, float]:
        return self.value, self.value


class Uniform(StrictSpec):
    """Uniform on [low, high]."""

    kind: Literal["uniform"] = "uniform"
    low: float
    high: float

    @model_validator(mode="after")
    def _ordered(self) -> Uniform:
        if self.low > self.high:
            raise ValueError(f"uniform: low ({self.low}) must be <= high ({self.high})")
        return self

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        return rng.uniform(self.low, self.high, n)

    @property
    def support(self) -> tuple[float, float]:
        return self.low, self.high


class Normal(StrictSpec):
    """Normal(mean, std), optionally clipped to [clip_low, clip_high]."""

    kind: Literal["normal"] = "normal"
    mean: float
    std: float = Field(ge=0.0)
    clip_low: float | None = None
    clip_high: float | None = None

    @model_validator(mode="after")
    def _ordered(self) -> Normal:
        if self.clip_low is not None and self.clip_high is not None and self.clip_low > self.clip_high:
            raise ValueError(f"normal: clip_low ({self.clip_low}) must be <= clip_high ({self.clip_high})")
        return self

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        x = rng.normal(self.mean, self.std, n)
        return np.clip(x, self.clip_low, self.clip_high) if self._clipped else x

    @property
    def _clipped(self) -> bool:
        return self.clip_low is not None or self.clip_high is not None

    @property
    def support(self) -> tuple[float, float]:
        low = -math.inf if self.clip_low is None else self.clip_low
        high = math.inf if self.clip_high is None else self.clip_high
        return low, high


class Choice(StrictSpec):
    """One of ``values``, with optional ``weights`` (normalised)."""

    kind: Literal["choice"] = "choice"
    values: list[float] = Field(min_length=1, max_length=MAX_CHOICES)
    weights: list[Annotated[float, Field(ge=0.0)]] | None = Field(
        None, min_length=1, max_length=MAX_CHOICES, description="one per value, >= 0, summing to more than 0"
    )

    @model_validator(mode="after")
    def _weights(self) -> Choice:
        if self.weights is not None:
            if len(self.weights) != len(self.values):
                raise ValueError(
                    f"choice: {len(self.weights)} weights for {len(self.values)} values; give one per value"
                )
            total = sum(self.weights)
            if any(w < 0 for w in self.weights) or not 0 < total < math.inf:
                raise ValueError("choice: weights must be >= 0 and sum to a finite number more than 0")
        return self

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        p = None if self.weights is None else np.asarray(self.weights) / np.sum(self.weights)
        return rng.choice(np.asarray(self.values, dtype=np.float64), size=n, p=p)

    @property
    def support(self) -> tuple[float, float]:
        return min(self.values), max(self.values)


#: The field that tells each kind apart when ``kind`` is left out (checked in this order).
_KIND_FIELDS = (("value", "constant"), ("values", "choice"), ("weights", "choice"), ("mean", "normal"),
                ("std", "normal"), ("clip_low", "normal"), ("clip_high", "normal"), ("low", "uniform"),
                ("high", "uniform"))  # fmt: skip


def _kind(value: Any) -> str | None:
    """The distribution's kind: its ``kind``, else what its fields say (None: neither; a 422 then)."""
    if not isinstance(value, dict):
        return getattr(value, "kind", None)
    if "kind" in value:
        return value["kind"] if isinstance(value["kind"], str) else None
    return next((kind for name, kind in _KIND_FIELDS if name in value), None)


Distribution = Annotated[
    Annotated[Constant, Tag("constant")]
    | Annotated[Uniform, Tag("uniform")]
    | Annotated[Normal, Tag("normal")]
    | Annotated[Choice, Tag("choice")],
    Discriminator(
        _kind,
        custom_error_type="distribution_kind",
        custom_error_message="a distribution needs a 'kind' (constant, uniform, normal or choice) or its fields",
    ),
]


def check_support(name: str, dist: Distribution, low: float, high: float, low_open: bool = False) -> None:
    lo, hi = dist.support
    bad_low = lo <= low if low_open else lo < low
    if bad_low or hi > high:
        bracket = "(" if low_open else "["
        raise ValueError(
            f"{name}: the distribution's range [{lo:g}, {hi:g}] leaves the allowed range "
            f"{bracket}{low:g}, {high:g}]; clip it or change its parameters"
        )


class ObjectDistribution(StrictSpec):
    """p(φ): one distribution per superquadric parameter. Semi-axes in metres. Defaults are the seed's."""

    a1: Distribution = Uniform(low=0.02, high=0.05)
    a2: Distribution = Uniform(low=0.02, high=0.05)
    a3: Distribution = Uniform(low=0.05, high=0.10)
    eps1: Distribution = Uniform(low=EPS_MIN, high=EPS_MAX)
    eps2: Distribution = Uniform(low=EPS_MIN, high=EPS_MAX)

    @model_validator(mode="after")
    def _in_range(self) -> ObjectDistribution:
        for name, (low, high) in ShapeParams.BOUNDS.items():  # lower bounds excluded
            check_support(name, getattr(self, name), low, high, low_open=True)
        return self

    def sample(self, rng: np.random.Generator, n: int) -> list[ShapeParams]:
        cols = {k: getattr(self, k).sample(rng, n) for k in ("a1", "a2", "a3", "eps1", "eps2")}
        return [ShapeParams(**{k: float(v[i]) for k, v in cols.items()}) for i in range(n)]


#: Most objects one library distribution may name.
MAX_LIBRARY_OBJECTS = 64
#: A library object may be scaled within this range (1: as uploaded).
SCALE_RANGE = (0.5, 2.0)


class ObjectWeight(StrictSpec):
    """One of the tenant's library objects (``POST /objects``), and how often it is drawn."""

    id: str = Field(pattern=run_id_pattern(ids.OBJECT), description="an object id, as POST /objects returned it")
    weight: float = Field(1.0, gt=0.0, le=1e6, description="relative frequency (normalised over the objects)")


class LibraryObjectRef(ObjectWeight):
    """A library object in a run, resolved by the server to the content the run grasps."""

    content_sha256: str | None = Field(
        None, pattern="^[0-9a-f]{64}$", description="set by the server: the object's file as the job grasps it"
    )
    model_id: str | None = Field(None, pattern="^[0-9a-f]{16}$", description="set by the server: its model")


class LibraryObjects(StrictSpec):
    """p(φ) over the tenant's own objects: each drawn by weight, scaled by a draw of ``scale``, placed standing
    as its file stands it or lying in its most stable rest pose."""

    kind: Literal["library"]
    objects: list[LibraryObjectRef] = Field(min_length=1, max_length=MAX_LIBRARY_OBJECTS)
    scale: Distribution = Constant(value=1.0)
    pose: Literal["rest", "standing"] = "rest"

    @model_validator(mode="after")
    def _in_range(self) -> LibraryObjects:
        check_support("scale", self.scale, *SCALE_RANGE)
        return self

    def sample(self, rng: np.random.Generator, n: int) -> list[tuple[LibraryObjectRef, float]]:
        """``n`` draws of (object, scale)."""
        weights = np.array([o.weight for o in self.objects])
        picks = rng.choice(len(self.objects), size=n, p=weights / weights.sum())
        scales = self.scale.sample(rng, n)
        return [(self.objects[int(i)], float(scales[k])) for k, i in enumerate(picks)]


#: Largest spread of a mixture component: relative σ of a semi-axis, absolute σ of an exponent.
MAX_SPREAD = 0.5


class MixtureComponent(StrictSpec):
    """One superquadric of a mixture (semi-axes in metres) and its relative frequency."""

    a1: float = Field(gt=ShapeParams.BOUNDS["a1"][0], le=ShapeParams.BOUNDS["a1"][1])
    a2: float = Field(gt=ShapeParams.BOUNDS["a2"][0], le=ShapeParams.BOUNDS["a2"][1])
    a3: float = Field(gt=ShapeParams.BOUNDS["a3"][0], le=ShapeParams.BOUNDS["a3"][1])
    eps1: float = Field(ge=EPS_MIN, le=EPS_MAX)
    eps2: float = Field(ge=EPS_MIN, le=EPS_MAX)
    weight: float = Field(1.0, gt=0.0, le=1e6)


class SuperquadricMixture(StrictSpec):
    """p(φ) as superquadrics drawn around given ones (``POST /objects/fit-distribution`` fits it to library
    objects): a component by weight, its semi-axes scaled by exp(N(0, ``axis_spread``)), its exponents moved by
    N(0, ``eps_spread``), each clipped to its allowed range."""

    kind: Literal["mixture"]
    components: list[MixtureComponent] = Field(min_length=1, max_length=MAX_LIBRARY_OBJECTS)
    axis_spread: float = Field(0.1, ge=0.0, le=MAX_SPREAD, description="relative σ of each semi-axis")
    eps_spread: float = Field(0.1, ge=0.0, le=MAX_SPREAD, description="σ of each exponent")

    def sample(self, rng: np.random.Generator, n: int) -> list[ShapeParams]:
        weights = np.array([c.weight for c in self.components])
        picks = rng.choice(len(self.components), size=n, p=weights / weights.sum())
        axis_factors = np.exp(rng.normal(0.0, self.axis_spread, (n, 3)))
        eps_offsets = rng.normal(0.0, self.eps_spread, (n, 2))
        low, high = ShapeParams.BOUNDS["a1"]
        shapes = []
        for k, i in enumerate(picks):
            c = self.components[int(i)]
            axes = np.clip(np.array([c.a1, c.a2, c.a3]) * axis_factors[k], low * 1.01, high)
            eps = np.clip(np.array([c.eps1, c.eps2]) + eps_offsets[k], EPS_MIN, EPS_MAX)
            a1, a2, a3 = (float(v) for v in axes)
            shapes.append(ShapeParams(a1=a1, a2=a2, a3=a3, eps1=float(eps[0]), eps2=float(eps[1])))
        return shapes


def _object_distribution_kind(value: Any) -> str:
    kind = value.get("kind") if isinstance(value, dict) else getattr(value, "kind", None)
    return kind if kind in ("library", "mixture") else "superquadric"


#: p(φ): superquadrics drawn per parameter (the default), around given ones (a mixture), or the tenant's
#: library objects.
AnyObjectDistribution = Annotated[
    Annotated[ObjectDistribution, Tag("superquadric")]
    | Annotated[SuperquadricMixture, Tag("mixture")]
    | Annotated[LibraryObjects, Tag("library")],
    Discriminator(_object_distribution_kind),
]


class SkillDistribution(StrictSpec):
    """p(z): approach elevation above the table (degrees), azimuth (degrees), stand-off distance (metres).

    Defaults are the seed's top-down grasps: elevation 80° ± 10°.
    """

    elevation_deg: Distribution = Uniform(low=70.0, high=90.0)
    azimuth_deg: Distribution = Uniform(low=-180.0, high=180.0)
    standoff_m: Distribution = Constant(value=0.12)

    @model_validator(mode="after")
    def _in_range(self) -> SkillDistribution:
        for name, (low, high) in SkillParams.BOUNDS.items():
            check_support(name, getattr(self, name), low, high)
        return self

    def sample(self, rng: np.random.Generator, n: int) -> list[SkillParams]:
        el = self.elevation_deg.sample(rng, n)
        az = self.azimuth_deg.sample(rng, n)
        so = self.standoff_m.sample(rng, n)
        return [
            SkillParams(elevation_deg=float(el[i]), azimuth_deg=float(az[i]), standoff_m=float(so[i])) for i in range(n)
        ]
