"""The training record says what happened: it ends failed with the error whatever fails, a retry starts from
nothing, training stops at the total asked for, and a spec the simulator cannot run is refused up front."""

from pathlib import Path
from typing import Any

import pytest
from dexfactory.rl import train as trainer
from dexfactory.rl.policy_record import PolicyRecord, policy_record_key, read_policy_record
from dexfactory.rl.spec import PPOParams, TrainingSpec
from dexfactory.rl.train import _learning_rate, train
from dexfactory.skill.timing import SkillTiming
from dexfactory.storage import LocalStore
from pydantic import ValidationError

#: One rollout of 256 steps is 4× the total: PPO alone would run 256 steps and evaluate 4 times.
OVERSHOOT = TrainingSpec(
    total_timesteps=64,
    n_envs=1,
    ppo=PPOParams(n_steps=256, batch_size=64, n_epochs=1, lr_schedule="linear"),
    eval_every_timesteps=64,
    eval_shapes=1,
    validation_shapes=0,
)


@pytest.fixture
def store(tmp_path: Path) -> LocalStore:
    return LocalStore(tmp_path / "store")


def test_a_timing_the_simulator_cannot_run_is_refused_with_the_spec() -> None:
    with pytest.raises(ValidationError, match=r"control_hz \(7\.0\) must divide"):
        TrainingSpec(timing=SkillTiming(control_hz=7.0))


def test_training_stops_at_the_total_asked_for(store: LocalStore) -> None:
    record = train(OVERSHOOT, "short", store)
    assert record.status == "succeeded" and record.timesteps_done == 64
    assert [p["timesteps"] for p in record.learning_curve] == [64]


def test_the_linear_schedule_never_goes_below_zero() -> None:
    schedule = _learning_rate(PPOParams(lr_schedule="linear", learning_rate=1e-3))
    assert callable(schedule)
    assert schedule(1.0) == pytest.approx(1e-3) and schedule(0.5) == pytest.approx(5e-4)
    assert schedule(-0.28) == 0.0  # the remaining progress of a rollout that ends past the total


def test_a_failure_after_training_ends_the_record_failed_and_a_retry_starts_clean(
    store: LocalStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    earlier = PolicyRecord(
        policy_id="retry", status="queued", spec=OVERSHOOT, timesteps_done=128,
        learning_curve=[{"timesteps": 128, "residual_success": 1.0}], best={"timesteps": 128, "residual_success": 1.0},
    )  # fmt: skip
    store.put_json(policy_record_key("retry"), earlier.model_dump(mode="json"))  # what a handed-back try left
    seen: dict[str, Any] = {}

    def outage(*args: Any, **kwargs: Any) -> None:
        current = read_policy_record(store, "retry")
        seen["while_running"] = current
        raise OSError("the store went away")

    monkeypatch.setattr(trainer.ResidualTrainer, "validate_best", outage)
    with pytest.raises(OSError, match="the store went away"):
        train(OVERSHOOT, "retry", store)
    during = seen["while_running"]
    assert during is not None and during.status == "running" and during.learning_curve[0]["timesteps"] == 64
    record = read_policy_record(store, "retry")
    assert record is not None and record.status == "failed" and record.error == "OSError: the store went away"
    assert record.best is not None and record.best["timesteps"] == 64  # this try's, not the earlier 128


def test_a_trainer_that_cannot_be_built_fails_the_record(store: LocalStore, monkeypatch: pytest.MonkeyPatch) -> None:
    queued = PolicyRecord(policy_id="broken", status="queued", spec=OVERSHOOT)
    store.put_json(policy_record_key("broken"), queued.model_dump(mode="json"))

    def no_cases(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("no held-out cases")

    monkeypatch.setattr(trainer, "eval_cases", no_cases)
    with pytest.raises(RuntimeError):
        train(OVERSHOOT, "broken", store)
    record = read_policy_record(store, "broken")
    assert record is not None and record.status == "failed" and "no held-out cases" in (record.error or "")
