"""What the grasp skill knows of the robot hand: each variant's names and the wrist and grasp-site frames.

It sits below ``dexfactory.sim`` so the skill plans without importing the simulator; ``dexfactory.sim.hand``
loads the Menagerie model these names refer to.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

HandVariant = Literal["shadow_hand", "shadow_lite"]
HAND_VARIANTS: tuple[HandVariant, ...] = ("shadow_hand", "shadow_lite")

#: Grasp site position in the hand model's root frame with all joints at zero, metres. The scene attaches
#: the hand so that this frame's axes are the wrist frame: x = finger direction, z = palm normal (out of
#: the palm), y = z × x (toward the little finger; the thumb is at −y).
WRIST_IN_MODEL_M = np.array([0.213, 0.0, 0.01])
GRASP_SITE_IN_MODEL_M = np.array([0.337, 0.0, 0.045])


@dataclass(frozen=True)
class HandInfo:
    """Names in a hand variant that the skill, observations and rewards refer to."""

    variant: HandVariant
    fingertips: tuple[str, ...]  # distal bodies, thumb last
    finger_actuators: tuple[str, ...]  # every actuator except the two wrist ones, model order
    wrist_actuators: tuple[str, ...]
    #: One torque per finger, as the seed recorded (FF3/MF3/RF3/TH2, plus LF3 on the full hand).
    torque_joints: tuple[str, ...]

    @property
    def n_fingers(self) -> int:
        return len(self.fingertips)

    @property
    def action_size(self) -> int:
        """Entries of the observable action: the 6-D wrist displacement, then one target per finger actuator."""
        return 6 + len(self.finger_actuators)

    @property
    def thumb_actuator_mask(self) -> NDArray[np.bool_]:
        """True for the thumb's actuators, in ``finger_actuators`` order."""
        return np.array(["_THJ" in name for name in self.finger_actuators])


_FULL_FINGER_ACTUATORS = (
    "rh_A_THJ5", "rh_A_THJ4", "rh_A_THJ3", "rh_A_THJ2", "rh_A_THJ1",
    "rh_A_FFJ4", "rh_A_FFJ3", "rh_A_FFJ0",
    "rh_A_MFJ4", "rh_A_MFJ3", "rh_A_MFJ0",
    "rh_A_RFJ4", "rh_A_RFJ3", "rh_A_RFJ0",
    "rh_A_LFJ5", "rh_A_LFJ4", "rh_A_LFJ3", "rh_A_LFJ0",
)  # fmt: skip
#: The little finger's actuators, which the four-fingered ``shadow_lite`` lacks.
LITTLE_FINGER_ACTUATORS = ("rh_A_LFJ5", "rh_A_LFJ4", "rh_A_LFJ3", "rh_A_LFJ0")

HAND_INFO: dict[HandVariant, HandInfo] = {
    "shadow_hand": HandInfo(
        variant="shadow_hand",
        fingertips=("rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_lfdistal", "rh_thdistal"),
        finger_actuators=_FULL_FINGER_ACTUATORS,
        wrist_actuators=("rh_A_WRJ2", "rh_A_WRJ1"),
        torque_joints=("rh_FFJ3", "rh_MFJ3", "rh_RFJ3", "rh_LFJ3", "rh_THJ2"),
    ),
    "shadow_lite": HandInfo(
        variant="shadow_lite",
        fingertips=("rh_ffdistal", "rh_mfdistal", "rh_rfdistal", "rh_thdistal"),
        finger_actuators=tuple(a for a in _FULL_FINGER_ACTUATORS if a not in LITTLE_FINGER_ACTUATORS),
        wrist_actuators=("rh_A_WRJ2", "rh_A_WRJ1"),
        torque_joints=("rh_FFJ3", "rh_MFJ3", "rh_RFJ3", "rh_THJ2"),
    ),
}
