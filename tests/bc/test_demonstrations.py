"""Recorded demonstrations: successful noisy-expert trials of one object in a visual domain, written as a
dataset the importer accepts and BC reads, each episode replaying the evaluation's trial."""

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from dexfactory.bc.demonstrations import DemonstratorDriver, record_demonstrations
from dexfactory.bc.evaluation import evaluate, residual_skill
from dexfactory.bc.evaluation_record import EvaluationSpec
from dexfactory.datasets import layout
from dexfactory.datasets import open as open_dataset
from dexfactory.datasets.importer import ImportLimits, import_dataset
from dexfactory.skill.grasp_skill import GraspSkill
from dexfactory.storage import LocalStore

BOX: dict[str, Any] = {"a1": 0.03, "a2": 0.03, "a3": 0.06, "eps1": 0.2, "eps2": 0.2}


def spec(trials: int = 4, objects: int = 1) -> EvaluationSpec:
    return EvaluationSpec.model_validate({
        "policy": {"kind": "reference"},
        "objects": [{"name": f"box{i}", "group": "ID", "shape": BOX, "rgb": [1.0, 0.5, 0.05], "density_kg_m3": 300,
                     "friction": 0.8} for i in range(objects)],
        "domain": "heldout", "trials_per_object": trials, "seed": 3,
    })  # fmt: skip


def test_demonstrations_are_the_successful_trials_as_an_importable_dataset(tmp_path: Path) -> None:
    scratch, store = LocalStore(tmp_path / "scratch"), LocalStore(tmp_path / "store")
    expert = residual_skill(None, "default", "shadow_hand")
    demos = record_demonstrations(spec(), expert, scratch, "demos", count=2, action_noise=0.05, image_size=32)
    assert demos.attempted == 4 and demos.accepted >= 2
    manifest = import_dataset(
        LocalStore(scratch.path("datasets/demos")), store, "alpha", "real", source_uri="local:demos",
        limits=ImportLimits(max_files=100, max_bytes=2**30),
    )  # fmt: skip
    assert manifest["info"]["total_episodes"] == 2
    dataset = open_dataset(store.path(layout.dataset_prefix(layout.tenant_dataset_id("alpha", "real")).rstrip("/")))
    assert dataset.cameras == ["left"]
    frames = dataset.episode_frames(0)
    assert frames.shape[1:] == (32, 32, 3)
    assert len(frames) == round(6.0 * 10)  # the trial's horizon (6 s at 10 Hz), not ξ's 43 steps
    # The physics the demonstrations used is the object's, recorded in the dataset's spec.
    scene = demos.manifest["jobs"][0]["spec"]["scene"]
    assert (scene["object_density_kg_m3"], scene["object_friction"]) == ({"kind": "constant", "value": 300.0}, 0.8)


def test_the_noise_changes_the_actions_and_a_seed_repeats_them() -> None:
    def actions(noise: float) -> np.ndarray:
        driver = DemonstratorDriver(GraspSkill(), noise, "left", 32)
        evaluate(spec(trials=1), None, "local", driver=driver)
        return driver.episodes[0].action

    quiet, noisy = actions(0.0), actions(0.3)
    assert np.array_equal(noisy, actions(0.3))
    assert not np.allclose(quiet, noisy)


def test_too_few_successes_and_several_objects_are_refused(tmp_path: Path) -> None:
    store = LocalStore(tmp_path)
    with pytest.raises(ValueError, match="one object"):
        record_demonstrations(spec(objects=2), GraspSkill(), store, "demos", count=1, image_size=32)
    with pytest.raises(ValueError, match="raise trials_per_object"):
        record_demonstrations(spec(trials=1), GraspSkill(), store, "demos", count=2, image_size=32)
