"""Fitting p(z) from wrist trajectories: a dataset generated from a known p(z) gives it back."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from dexfactory.config import RenderConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec
from dexfactory.datasets.skill_fit import ApproachEstimate, SkillFitError, fit_estimates, fit_skill_distribution
from dexfactory.distributions import Normal, SkillDistribution, Uniform
from dexfactory.generation.embedded import run_job
from dexfactory.storage import LocalStore
from typer.testing import CliRunner

TRUE_ELEVATION, TRUE_AZIMUTH = 75.0, 30.0


@pytest.fixture(scope="module")
def known(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 accepted episodes, elevation ~ N(75, 5), azimuth ~ N(30, 10), reference policy, 32 px. Only accepted
    episodes are kept, so the skill's failures thin some approaches out; this seed's twelve are a fair draw."""
    store = LocalStore(tmp_path_factory.mktemp("store"))
    spec = GenerationSpec(
        num_trajectories=12,
        shard_size=12,
        render=RenderConfig(width=32, height=32),
        seed=5,
        policy="reference",
        dataset=DatasetTarget(id="known"),
        skill_distribution={
            "elevation_deg": {"kind": "normal", "mean": TRUE_ELEVATION, "std": 5, "clip_low": 62, "clip_high": 88},
            "azimuth_deg": {"kind": "normal", "mean": TRUE_AZIMUTH, "std": 10, "clip_low": 0, "clip_high": 60},
        },
    )
    run_job(spec, store)
    return store.root / "datasets" / "known"


def test_fit_recovers_known_skill_distribution(known: Path) -> None:
    fit = fit_skill_distribution(LocalStore(known))
    dist = fit.skill_distribution
    assert fit.episodes == 12 and fit.skipped == 0
    assert isinstance(dist.elevation_deg, Normal) and isinstance(dist.azimuth_deg, Normal)
    assert abs(dist.elevation_deg.mean - TRUE_ELEVATION) < 4.0
    assert 2.0 < dist.elevation_deg.std < 10.0
    assert abs(dist.azimuth_deg.mean - TRUE_AZIMUTH) < 8.0
    # Per episode, the wrist trajectory agrees with the z each episode was generated with (our metadata,
    # which the fit never reads).
    ours = pd.concat(pd.read_parquet(p) for p in sorted((known / "meta/dexfactory").glob("*.parquet")))
    truth = ours.set_index("episode_index")
    errors = [abs(e.elevation_deg - truth.loc[e.episode_index, "skill.elevation_deg"]) for e in fit.estimates]
    assert float(np.median(errors)) < 2.0
    # Ready to put in a job.
    SkillDistribution.model_validate(fit.to_json()["skill_distribution"])


def test_cli_prints_the_fit_as_json(known: Path) -> None:
    from dexfactory.cli import app

    result = CliRunner().invoke(app, ["fit-skill-distribution", str(known), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output.strip().splitlines()[-1])
    assert out["episodes"] == 12 and out["elevation_deg"]["count"] == 12
    assert out["skill_distribution"]["elevation_deg"]["kind"] == "normal"


def test_cli_says_what_an_s3_dataset_needs_in_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    from dexfactory.cli import app

    monkeypatch.delenv("DEXFACTORY_S3_ENDPOINT", raising=False)
    result = CliRunner().invoke(app, ["fit-skill-distribution", "s3://bucket/datasets/x"])
    assert result.exit_code == 2, result.output  # a traceback was exit code 1
    assert result.output == (
        "error: s3:// URIs need DEXFACTORY_S3_ENDPOINT (host:port of the S3 server) in the environment\n"
    )
    result = CliRunner().invoke(app, ["fit-skill-distribution", "s3://"])
    assert result.exit_code == 2 and "an S3 URI looks like s3://bucket/prefix" in result.output


def _estimates(elevation: np.ndarray, azimuth: np.ndarray) -> list[ApproachEstimate]:
    return [
        ApproachEstimate(i, float(e), float(a), 0.1, 10)
        for i, (e, a) in enumerate(zip(elevation, azimuth, strict=True))
    ]


def test_flat_estimates_fit_uniform_and_vertical_approaches_leave_azimuth_free() -> None:
    rng = np.random.default_rng(0)
    flat = fit_estimates(_estimates(np.linspace(70, 89.9, 40), rng.normal(0, 1, 40)))
    assert isinstance(flat.skill_distribution.elevation_deg, Uniform)
    assert 69 < flat.skill_distribution.elevation_deg.low < 71 and flat.skill_distribution.elevation_deg.high <= 90
    vertical = fit_estimates(_estimates(np.full(10, 89.5), rng.uniform(-180, 180, 10)))
    assert vertical.skill_distribution.azimuth_deg == Uniform(low=-180, high=180)
    # Headings either side of ±180° are one cluster, not a spread over the circle.
    wrapped = fit_estimates(_estimates(np.full(20, 60.0), (rng.normal(180, 2, 20) + 180) % 360 - 180))
    az = wrapped.skill_distribution.azimuth_deg
    assert isinstance(az, Normal) and abs(abs(az.mean) - 180) < 1 and az.std < 3


def test_fit_refuses_a_dataset_without_wrist_positions(tmp_path: Path) -> None:
    with pytest.raises(SkillFitError, match=r"info\.json"):
        fit_skill_distribution(LocalStore(tmp_path))
