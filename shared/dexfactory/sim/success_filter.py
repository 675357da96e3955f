"""The episode filter: keep a trajectory only if the object was lifted and held without slipping, and then
stayed in the hand through a shake.

``success_filter`` judges the recorded episode (lift and hold); ``judge_shake`` adds the shake after it
(``GraspTask.shake`` runs it). The verdict carries its measurements, so a rejected episode says why.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from numpy.typing import NDArray

from dexfactory.config import SuccessConfig

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SuccessVerdict:
    """:param success: lifted and held.
    :param lift_height_m: the lowest height of the object above its resting height over the hold window.
    :param slip_m: the largest displacement of the object in the palm frame from the start of the lift to
        the end of the hold.
    :param held_s: how long (seconds) at the end of the episode the object stayed lifted.
    :param reason: "ok", or what failed.
    :param shake_slip_m: the largest displacement of the object in the palm frame during the shake (0 when
        no shake ran).
    :param shake_penetration_m: the deepest the hand was inside the object during the shake (0 when no
        shake ran).
    """

    success: bool
    lift_height_m: float
    slip_m: float
    held_s: float
    reason: str
    shake_slip_m: float = 0.0
    shake_penetration_m: float = 0.0

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class ShakeMeasurement:
    """Per control step of the shake: object height above rest (T,), position in the wrist frame (T, 3) and
    the deepest the hand is inside the object (T,), metres; ``before_m`` is the position in the wrist frame
    when the shake began."""

    lift_m: FloatArray
    object_in_palm_m: FloatArray
    before_m: FloatArray
    penetration_m: FloatArray


def success_filter(
    lift_m: FloatArray,
    object_in_palm_m: FloatArray,
    control_hz: float,
    config: SuccessConfig,
    *,
    lift_start: int | None = None,
) -> SuccessVerdict:
    """Judge an episode's lift and hold from per-control-step measurements.

    :param lift_m: (T,) object height above its resting height after each step, metres.
    :param object_in_palm_m: (T, 3) object position in the wrist frame after each step, metres.
    :param control_hz: rate of the samples.
    :param config: thresholds.
    :param lift_start: the first step of the lift: slip counts from the state before it (the grasp closed);
        None counts it over the hold window only.
    """
    lift_m = np.asarray(lift_m, dtype=np.float64)
    window = config.hold_samples(control_hz)
    lifted = lift_m >= config.lift_height_m
    # Length of the lifted run at the end of the episode.
    run = 0
    for flag in lifted[::-1]:
        if not flag:
            break
        run += 1
    held_s = max(0, run - 1) / control_hz
    tail = slice(max(0, len(lift_m) - window), len(lift_m))
    lift_tail = float(np.min(lift_m[tail])) if len(lift_m) else 0.0
    in_palm = np.asarray(object_in_palm_m, dtype=np.float64).reshape(-1, 3)
    first = tail.start if lift_start is None else min(max(0, lift_start - 1), tail.start)
    rel = in_palm[first:]
    slip = float(np.max(np.linalg.norm(rel - rel[0], axis=1))) if len(rel) else 0.0
    if run < window:
        if not lifted.any():
            reason = f"not lifted {config.lift_height_m * 100:.0f} cm (highest {float(lift_m.max()) * 100:.1f} cm)"
        elif not lifted[-1]:
            reason = "dropped after lifting"
        else:
            reason = f"held only {held_s:.2f} s < {config.hold_s} s"
        return SuccessVerdict(False, lift_tail, slip, held_s, reason)
    if slip > config.max_slip_m:
        return SuccessVerdict(False, lift_tail, slip, held_s, f"slipped {slip * 100:.1f} cm in the palm")
    return SuccessVerdict(True, lift_tail, slip, held_s, "ok")


def judge_shake(verdict: SuccessVerdict, shake: ShakeMeasurement, config: SuccessConfig) -> SuccessVerdict:
    """The verdict after the shake: a grasp that passed the hold must keep the object lifted and within
    ``max_slip_m`` of where it was in the palm, without the hand sinking more than
    ``shake.max_penetration_m`` into it."""
    if not verdict.success:
        return verdict
    moved = np.linalg.norm(np.asarray(shake.object_in_palm_m).reshape(-1, 3) - shake.before_m, axis=1)
    slip = float(np.max(moved)) if len(moved) else 0.0
    lowest = float(np.min(shake.lift_m)) if len(shake.lift_m) else verdict.lift_height_m
    deepest = float(np.max(shake.penetration_m)) if len(shake.penetration_m) else 0.0
    if lowest < config.lift_height_m:
        reason = f"dropped in the shake (down to {lowest * 100:.1f} cm)"
    elif slip > config.max_slip_m:
        reason = f"slipped {slip * 100:.1f} cm in the palm in the shake"
    elif deepest > config.shake.max_penetration_m:
        reason = (
            f"held by the hand {deepest * 1000:.1f} mm inside the object in the shake "
            f"(at most {config.shake.max_penetration_m * 1000:.1f} mm)"
        )
    else:
        return replace(verdict, shake_slip_m=slip, shake_penetration_m=deepest)
    return replace(verdict, success=False, shake_slip_m=slip, shake_penetration_m=deepest, reason=reason)
