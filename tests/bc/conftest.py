"""BC test data: two tiny generated datasets (32 px, reference skill) in a tenant's place of a local store."""

import shutil
from pathlib import Path

import pytest
from dexfactory.bc.spec import BCRunSpec, DatasetMix, Inputs, Optimisation, VisionBCModel
from dexfactory.config import RenderConfig
from dexfactory.datasets import DatasetTarget, GenerationSpec, layout
from dexfactory.generation.embedded import run_job
from dexfactory.storage import LocalStore

TENANT = "alpha"
#: (dataset id, episodes, seed): a "sim" dataset and a smaller "real" one.
DATASETS = (("sim", 4, 11), ("real", 2, 12))
SIZE = 32


@pytest.fixture(scope="session")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store folder holding ``datasets/alpha/sim`` (4 episodes) and ``datasets/alpha/real`` (2)."""
    root = tmp_path_factory.mktemp("bc-datasets")
    scratch = LocalStore(root / "scratch")
    for dataset_id, n, seed in DATASETS:
        spec = GenerationSpec(
            num_trajectories=n, shard_size=n, seed=seed, policy="reference",
            render=RenderConfig(width=SIZE, height=SIZE), dataset=DatasetTarget(id=dataset_id),
        )  # fmt: skip
        run_job(spec, scratch)
        target = root / "store" / layout.dataset_prefix(layout.tenant_dataset_id(TENANT, dataset_id))
        shutil.copytree(scratch.path(layout.dataset_prefix(dataset_id).rstrip("/")), target)
    return root / "store"


@pytest.fixture
def store(generated: Path, tmp_path: Path) -> LocalStore:
    """A fresh store with the generated datasets (copied, so runs of one test never meet another's)."""
    shutil.copytree(generated, tmp_path / "store")
    return LocalStore(tmp_path / "store")


def small_spec(**overrides: object) -> BCRunSpec:
    """A run small enough for a test: a tiny model, 32 px frames, batches of 16, one epoch."""
    fields: dict[str, object] = {
        "datasets": [DatasetMix(id="sim")],
        "inputs": Inputs(image_size=SIZE, crop=28),
        "model": VisionBCModel(encoder_channels=(8, 16), keypoints=8, hidden=(32,), chunk=2),
        "optimisation": Optimisation(batch_size=16, epochs=1, validation_fraction=0.25),
    }
    fields.update(overrides)
    return BCRunSpec.model_validate(fields)


def run_id(n: int) -> str:
    return f"bc-{n:012x}-{n:08x}"
