"""The episode filter: keep a trajectory only if the object was lifted and held without slipping.

The verdict carries its measurements, so a rejected episode says why.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from dexfactory.config import SuccessConfig

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SuccessVerdict:
    """:param success: lifted and held.
    :param lift_height_m: the lowest height of the object above its resting height over the hold window.
    :param slip_m: the largest displacement of the object in the palm frame over the hold window.
    :param held_s: how long (seconds) at the end of the episode the object stayed lifted.
    :param reason: "ok", or what failed.
    """

    success: bool
    lift_height_m: float
    slip_m: float
    held_s: float
    reason: str

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def success_filter(
    lift_m: FloatArray, object_in_palm_m: FloatArray, control_hz: float, config: SuccessConfig
) -> SuccessVerdict:
    """Judge an episode from per-control-step measurements.

    :param lift_m: (T,) object height above its resting height, metres.
    :param object_in_palm_m: (T, 3) object position in the wrist frame, metres.
    :param control_hz: rate of the samples.
    :param config: thresholds.
    """
    lift_m = np.asarray(lift_m, dtype=np.float64)
    window = max(1, math.ceil(config.hold_s * control_hz - 1e-9) + 1)  # samples spanning hold_s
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
    rel = np.asarray(object_in_palm_m, dtype=np.float64)[tail]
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
