import numpy as np
from dexfactory.config import SuccessConfig
from dexfactory.sim.success_filter import success_filter

HZ = 10.0


def _palm(n: int) -> np.ndarray:
    return np.zeros((n, 3))


def test_lifted_and_held_is_accepted() -> None:
    lift = np.concatenate([np.zeros(20), np.linspace(0, 0.1, 10), np.full(8, 0.1)])
    v = success_filter(lift, _palm(len(lift)), HZ, SuccessConfig())
    assert v.success and v.reason == "ok"
    assert v.lift_height_m >= 0.09 and v.held_s >= 0.5


def test_released_object_is_rejected() -> None:
    lift = np.concatenate([np.linspace(0, 0.1, 10), np.full(5, 0.1), np.full(5, 0.0)])
    v = success_filter(lift, _palm(len(lift)), HZ, SuccessConfig())
    assert not v.success and v.reason == "dropped after lifting"


def test_short_hold_and_slip_are_rejected() -> None:
    lift = np.concatenate([np.zeros(10), np.full(3, 0.08)])
    v = success_filter(lift, _palm(len(lift)), HZ, SuccessConfig())
    assert not v.success and v.reason.startswith("held only")
    lift = np.full(12, 0.08)
    palm = np.zeros((12, 3))
    palm[-3:, 2] = 0.03  # slides 3 cm in the palm during the hold
    v = success_filter(lift, palm, HZ, SuccessConfig(max_slip_m=0.02))
    assert not v.success and "slipped" in v.reason and v.slip_m == 0.03


def test_never_lifted_reports_its_height() -> None:
    v = success_filter(np.full(30, 0.01), _palm(30), HZ, SuccessConfig())
    assert not v.success and "highest 1.0 cm" in v.reason
