"""Closed-loop evaluation: deterministic for a seed, residual and BC policies run, a BC policy never sees the
privileged state, the held-out domain lies outside the generation randomization, the worker task records it."""

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from dexfactory.bc.domains import GENERATION, HELDOUT, VisualDomain
from dexfactory.bc.evaluation import (
    BCDriver,
    PrivilegedStateError,
    evaluate,
    residual_skill,
    trial_cases,
)
from dexfactory.bc.evaluation_record import EvaluationRecord, EvaluationSpec, read_evaluation, write_evaluation
from dexfactory.bc.spec import BCRunSpec
from dexfactory.config import RandomizationConfig, RenderConfig, SimConfig
from dexfactory.distributions import Uniform
from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.jobs.record import now
from dexfactory.rl.checkpoints import PolicyNotFoundError
from dexfactory.rl.policy_record import policy_record_key, shipped_record
from dexfactory.sim.grasp_task import GraspObservation, GraspTask
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.skill.params import SkillParams
from dexfactory.storage import LocalStore
from pydantic import ValidationError

BOX: dict[str, Any] = {"a1": 0.03, "a2": 0.03, "a3": 0.06, "eps1": 0.2, "eps2": 0.2}
SMALL_BOX = {"a1": 0.025, "a2": 0.03, "a3": 0.055, "eps1": 0.2, "eps2": 0.2}


def spec(**overrides: Any) -> EvaluationSpec:
    body: dict[str, Any] = {
        "policy": {"kind": "reference"},
        "objects": [
            {"name": "orange_box", "group": "ID", "shape": BOX, "rgb": [1.0, 0.5, 0.05], "density_kg_m3": 150},
            {"name": "green_box", "group": "OOD", "shape": SMALL_BOX, "rgb": [0.1, 0.8, 0.1], "density_kg_m3": 150},
        ],
        "domain": "heldout",
        "trials_per_object": 2,
        "seed": 3,
    }
    body.update(overrides)
    return EvaluationSpec.model_validate(body)


def test_the_reference_skill_gives_the_same_table_twice(tmp_path: Path) -> None:
    store = LocalStore(tmp_path)
    first = evaluate(spec(), store, "alpha", evaluation_id="eval-a")
    strips = {o.name: store.get_bytes(o.strip) for o in first.objects if o.strip}
    again = evaluate(spec(), store, "alpha", evaluation_id="eval-a")
    assert again == first
    assert {o.name: store.get_bytes(o.strip) for o in again.objects if o.strip} == strips  # same pixels
    assert [(o.name, o.group, o.trials) for o in first.objects] == [("orange_box", "ID", 2), ("green_box", "OOD", 2)]
    assert first.groups["ID"].trials == first.groups["OOD"].trials == 2
    assert sum(o.successes for o in first.objects) >= 3, first.objects  # easy boxes, top-down
    assert first.objects[0].table == f"{first.objects[0].successes}/2 ({first.objects[0].successes * 50}%)"
    assert strips["orange_box"].startswith(b"\x89PNG")
    assert first.domain == HELDOUT
    assert "orange_box" in first.text() and "all OOD" in first.text()


def test_trial_k_is_the_same_case_for_every_object_and_varies_with_k() -> None:
    cases = trial_cases(spec(trials_per_object=3))
    assert cases == trial_cases(spec(trials_per_object=3, objects=spec().objects[:1]))
    assert len({c.episode_seed for c in cases}) == 3
    assert trial_cases(spec(seed=4, trials_per_object=3)) != cases


def test_the_shipped_residual_runs(tmp_path: Path) -> None:
    one = spec(policy={"kind": "residual", "id": "default"}, objects=spec().objects[:1], trials_per_object=1)
    results = evaluate(one, LocalStore(tmp_path), "alpha")
    assert results.objects[0].trials == 1 and results.groups["OOD"].trials == 0


class _Snooping:
    """A BC policy that tries to read the privileged state."""

    spec = BCRunSpec.model_validate({"datasets": [{"id": "sim"}], "inputs": {"image_size": 64, "crop": 64}})

    def __init__(self) -> None:
        pass

    def reset(self) -> None:
        pass

    def act(self, observation: GraspObservation) -> np.ndarray:
        return np.asarray(observation.privileged)


def _dims() -> dict[str, int]:
    """The sizes of the BC inputs and action for the Shadow Hand (from one observation)."""
    task = GraspTask(GraspSimulation(SimConfig(render=RenderConfig(enabled=False))))
    task.reset(ShapeParams(**BOX), SkillParams(elevation_deg=90.0, azimuth_deg=0.0), 0)
    observation = task.observe()
    return {"state": len(observation.proprioception), "contacts": len(observation.contacts),
            "action": 6 + len(task.command().q)}  # fmt: skip


class _Recording(_Snooping):
    """A BC policy that keeps the wrist where it is and records what it was shown."""

    def __init__(self, n_action: int) -> None:
        self.n_action = n_action
        self.seen: list[tuple[tuple[str, ...], tuple[int, ...]]] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def act(self, observation: GraspObservation) -> np.ndarray:
        self.seen.append((tuple(sorted(observation.frames)), observation.frames["left"].shape))
        return np.zeros(self.n_action, dtype=np.float32)


BC_ONE = {"policy": {"kind": "bc", "id": "bc-000000000000-00000000"}, "trials_per_object": 1}


def test_a_bc_policy_never_sees_the_privileged_state() -> None:
    one = spec(**BC_ONE, objects=spec().objects[:1])
    with pytest.raises(PrivilegedStateError):
        evaluate(one, None, "alpha", driver=BCDriver(_Snooping()))


def test_a_bc_policy_sees_its_camera_at_its_image_size_and_runs() -> None:
    from dexfactory.bc.data import Normalization
    from dexfactory.bc.policy import BCPolicy, build_net
    from dexfactory.datasets.features import ACTION, STATE

    dims = _dims()
    recording = _Recording(dims["action"])
    one = spec(**BC_ONE, objects=spec().objects[:1])
    results = evaluate(one, None, "alpha", driver=BCDriver(recording))
    assert recording.resets == 1 and len(recording.seen) == round(one.horizon_s * 10)
    assert set(recording.seen) == {(("left",), (64, 64, 3))}
    assert results.objects[0].successes == 0  # fingers at zero, never closing: nothing lifts
    # A real (untrained) BCPolicy runs too: it reads nothing privileged, its actions go through the inverse.
    bc_spec = BCRunSpec.model_validate(
        {"datasets": [{"id": "sim"}], "inputs": {"image_size": 64, "crop": 56},
         "model": {"encoder_channels": [8], "keypoints": 8, "hidden": [32]}}
    )  # fmt: skip
    stats = {
        STATE: {"mean": [0.0] * dims["state"], "std": [1.0] * dims["state"]},
        ACTION: {"mean": [0.0] * dims["action"], "std": [1e-3] * dims["action"]},
    }
    policy = BCPolicy(net=build_net(bc_spec, dims), spec=bc_spec, normalization=Normalization(stats))
    assert evaluate(one, None, "alpha", driver=BCDriver(policy)).objects[0].trials == 1


def test_the_heldout_domain_lies_outside_the_generation_randomization() -> None:
    generation = RandomizationConfig()
    assert VisualDomain() == GENERATION and GENERATION.randomization == generation

    def outside(value: float, dist: object) -> bool:
        assert isinstance(dist, Uniform)
        return not dist.low <= value <= dist.high

    assert HELDOUT.camera_offset_m is not None and HELDOUT.camera_rotation_deg is not None
    assert any(outside(v, generation.camera_position_jitter_m) for v in HELDOUT.camera_offset_m)
    assert any(outside(v, generation.camera_rotation_jitter_deg) for v in HELDOUT.camera_rotation_deg)
    assert HELDOUT.light_intensity_scale is not None and outside(
        HELDOUT.light_intensity_scale, generation.light_intensity_scale
    )
    assert HELDOUT.table_texture == "plain" and HELDOUT.image_noise_std > 0  # generation: wood, no noise
    # The object's pose still varies per trial as in generation.
    assert HELDOUT.randomization.object_yaw_deg == generation.object_yaw_deg


@pytest.mark.parametrize(
    "change",
    [
        {"policy": {"kind": "bc"}},  # bc needs an id
        {"policy": {"kind": "reference", "id": "x"}},
        {"objects": []},
        {"objects": [{"name": "x", "group": "ID", "shape": dict(BOX, eps1=0.0), "rgb": [1, 1, 1]}]},
        {"objects": [{"name": "x", "group": "ID", "shape": BOX, "rgb": [1.5, 0, 0]}]},
        {"objects": [{"name": "x", "group": "XX", "shape": BOX, "rgb": [1, 0, 0]}]},
        {"trials_per_object": 0},
        {"trials_per_object": 201},
        {"horizon_s": 3.0},  # shorter than the reference trajectory
        {"domain": "lab"},
        {"domain": {"camera_offset_m": [0.5, 0, 0]}},
        {"surprise": 1},
    ],
)
def test_an_invalid_spec_is_refused(change: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        spec(**change)


def test_the_worker_task_records_progress_and_results(tmp_path: Path) -> None:
    from services.bc_trainer.evaluation_task import run_evaluation

    store = LocalStore(tmp_path)
    one = spec(objects=spec().objects[:1], trials_per_object=1)
    write_evaluation(
        store, EvaluationRecord(evaluation_id="eval-x", tenant="alpha", spec=one, status="queued", created_at=now())
    )
    run_evaluation("eval-x", store)
    record = read_evaluation(store, "eval-x")
    assert record is not None and record.status == "succeeded" and record.results is not None
    assert record.progress.trials_done == record.progress.trials_total == 1
    assert record.tenant == "alpha" and record.results.objects[0].trials == 1
    assert store.exists("evaluations/eval-x/strips/orange_box.png")


def test_a_residual_trained_over_another_reference_skill_is_not_evaluated(tmp_path: Path) -> None:
    """The worker checks the record again before it loads the checkpoint: an older record is refused."""
    store, shipped = LocalStore(tmp_path), shipped_record()
    assert shipped is not None
    old = shipped.model_copy(update={"policy_id": "pol-old", "tenant": "alpha", "reference_skill_version": None})
    store.put_json(policy_record_key("pol-old"), old.model_dump(mode="json"))
    with pytest.raises(PolicyNotFoundError, match="trained over version 1 of the reference skill"):
        residual_skill(store, "pol-old", "shadow_hand")
