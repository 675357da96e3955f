import numpy as np
import pytest
from dexfactory.distributions import Choice, Constant, Normal, ObjectDistribution, SkillDistribution, Uniform
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.skill.params import SkillParams, SkillParamsError
from pydantic import ValidationError


def test_seed_defaults() -> None:
    skills = SkillDistribution().sample(np.random.default_rng(1), 500)
    elevations = np.array([z.elevation_deg for z in skills])
    assert elevations.min() >= 70 and elevations.max() <= 90
    shapes = ObjectDistribution().sample(np.random.default_rng(1), 500)
    a3 = np.array([s.a3 for s in shapes])
    assert a3.min() >= 0.05 and a3.max() <= 0.10


def test_sampling_is_reproducible() -> None:
    a = ObjectDistribution().sample(np.random.default_rng(7), 5)
    b = ObjectDistribution().sample(np.random.default_rng(7), 5)
    assert a == b


def test_distribution_kinds() -> None:
    rng = np.random.default_rng(0)
    assert np.all(Constant(value=2.0).sample(rng, 3) == 2.0)
    assert np.all(np.isin(Choice(values=[1.0, 2.0], weights=[0.0, 1.0]).sample(rng, 20), [2.0]))
    clipped = Normal(mean=0.0, std=10.0, clip_low=-1.0, clip_high=1.0).sample(rng, 200)
    assert clipped.min() >= -1.0 and clipped.max() <= 1.0


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Uniform(low=2.0, high=1.0), "low .* must be <= high"),
        (lambda: ObjectDistribution(eps1=Uniform(low=0.5, high=2.5)), r"eps1: .* leaves the allowed range"),
        (lambda: ObjectDistribution(a1=Constant(value=0.0)), r"a1: .* allowed range \(0.005, 1\]"),
        (lambda: ObjectDistribution(a2=Normal(mean=0.03, std=0.01)), r"a2: .*clip it"),
        (lambda: SkillDistribution(elevation_deg=Uniform(low=80, high=100)), "elevation_deg"),
        (lambda: Uniform(low=float("nan"), high=1.0), "finite number"),
        (lambda: Choice(values=[1.0], weights=[1.0, 2.0]), "one per value"),
        (lambda: Choice(values=[1.0, 2.0], weights=[1e308, 1e308]), "sum to a finite number"),
        (lambda: Choice(values=[1.0, 2.0], weights=[0.0, 0.0]), "sum to a finite number more than 0"),
    ],
)
def test_invalid_distributions_name_the_field(make: object, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        make()  # type: ignore[operator]


def test_skill_params_validate() -> None:
    with pytest.raises(SkillParamsError, match=r"elevation_deg must be in \[10, 90\]"):
        SkillParams(elevation_deg=95.0)
    up = SkillParams(elevation_deg=90.0).approach_from
    np.testing.assert_allclose(up, [0.0, 0.0, 1.0], atol=1e-12)


def test_distribution_ranges_are_the_parameters_own() -> None:
    for name, (low, high) in SkillParams.BOUNDS.items():
        SkillDistribution(**{name: Constant(value=low)})
        SkillDistribution(**{name: Constant(value=high)})
        with pytest.raises(ValidationError, match=name):
            SkillDistribution(**{name: Constant(value=high + 1.0)})
    for name, (low, high) in ShapeParams.BOUNDS.items():
        ObjectDistribution(**{name: Constant(value=high)})
        with pytest.raises(ValidationError, match=rf"{name}: .* allowed range \({low:g}, {high:g}\]"):
            ObjectDistribution(**{name: Constant(value=low)})  # the lower bound is excluded
