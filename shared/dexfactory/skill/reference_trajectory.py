"""The reference grasp trajectory ξ_t(z, o).

A hand pose is x = (R, p, q): wrist orientation (world, 3×3), wrist position (world, metres) and the
finger actuator targets (radians; tendon-coupled joints take the sum of their two angles). The trajectory
interpolates from the pre-grasp pose x0 — set by the skill parameters z — to the grasp pose xg — computed
from the object's geometry — over the approach phase (R by slerp, p and q linearly), then closes the
fingers, lifts, and holds.

The grasp pose follows what worked for this hand on superquadrics in the team's trials: the
palm's normal along the approach, the object's long horizontal axis across the palm (so fingers and thumb
close over its short side), the fingers pointing down the palm's slope, the object offset toward the wrist
and toward the thumb, the palm brought to the object's top, the thumb pre-rotated under the palm before
contact and closing ahead of the fingers. A change to any of it for the same inputs bumps
``skill.version.REFERENCE_SKILL_VERSION``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dexfactory.geometry.object_geometry import ObjectGeometry
from dexfactory.geometry.transforms import slerp_matrix
from dexfactory.skill.hand_info import GRASP_SITE_IN_MODEL_M, WRIST_IN_MODEL_M, HandInfo
from dexfactory.skill.params import SkillParams
from dexfactory.skill.timing import SkillTiming

FloatArray = NDArray[np.float64]

#: Grasp site in the wrist frame, metres.
GRASP_SITE_IN_WRIST_M = GRASP_SITE_IN_MODEL_M - WRIST_IN_MODEL_M


@dataclass(frozen=True)
class GraspPlanParams:
    """How the grasp pose xg is derived from the object's geometry (metres, radians).

    :param wrist_offset_m: object centre toward the wrist from the grasp site, a constant part ...
    :param wrist_offset_per_width: ... plus this fraction of the object's half-width along the fingers, so
        the fingers, curling down just past the knuckles, meet the far side of small and large objects.
    :param thumb_offset_m: object centre toward the thumb (−y of the wrist frame).
    :param site_depth_m: grasp site beyond the object's top along the approach (negative: into it); the
        palm surface is ≈2.3 cm behind the site, so −2.3 cm brings the palm to the top without pressing
        into it (the earlier −3.3 cm commanded it 1 cm in, a force only the weld's stiffness bounded).
    :param preshape: finger actuator targets before contact (thumb rotated under the palm; the fingers open
        but bent at the knuckle (J3 0.6 rad), so their tips start closer to the object's far side).
    :param closed: finger actuator targets when closed. The actuators are weak (force ±1): targets past
        the object's surface keep the fingers pressing. The thumb's tip flexes fully (THJ1 at its 90° limit)
        so it hooks under narrow objects instead of pushing on their side, where they slipped in the palm.
    :param thumb_lead: the fraction of the close phase by which the thumb starts ahead of the fingers; each
        closes over the remaining ``1 − thumb_lead`` of it. The thumb then braces the object's near side
        before the fingers pull on its far side, which would otherwise roll flat objects out of the fingertips.
    """

    wrist_offset_m: float = 0.0
    wrist_offset_per_width: float = 0.6
    thumb_offset_m: float = 0.045
    site_depth_m: float = -0.023
    preshape: tuple[tuple[str, float], ...] = (
        ("rh_A_THJ5", -0.5), ("rh_A_THJ4", 1.2), ("rh_A_THJ3", 0.0), ("rh_A_THJ2", 0.0), ("rh_A_THJ1", 0.0),
        ("rh_A_FFJ4", 0.0), ("rh_A_FFJ3", 0.6), ("rh_A_FFJ0", 0.2),
        ("rh_A_MFJ4", 0.0), ("rh_A_MFJ3", 0.6), ("rh_A_MFJ0", 0.2),
        ("rh_A_RFJ4", 0.0), ("rh_A_RFJ3", 0.6), ("rh_A_RFJ0", 0.2),
        ("rh_A_LFJ5", 0.0), ("rh_A_LFJ4", 0.0), ("rh_A_LFJ3", 0.6), ("rh_A_LFJ0", 0.2),
    )  # fmt: skip
    closed: tuple[tuple[str, float], ...] = (
        ("rh_A_THJ5", 0.6), ("rh_A_THJ4", 1.22), ("rh_A_THJ3", 0.2), ("rh_A_THJ2", 0.45), ("rh_A_THJ1", 1.57),
        ("rh_A_FFJ4", 0.0), ("rh_A_FFJ3", 1.57), ("rh_A_FFJ0", 3.0),
        ("rh_A_MFJ4", 0.0), ("rh_A_MFJ3", 1.57), ("rh_A_MFJ0", 3.0),
        ("rh_A_RFJ4", 0.0), ("rh_A_RFJ3", 1.57), ("rh_A_RFJ0", 3.0),
        ("rh_A_LFJ5", 0.4), ("rh_A_LFJ4", 0.0), ("rh_A_LFJ3", 1.57), ("rh_A_LFJ0", 3.0),
    )  # fmt: skip
    thumb_lead: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 <= self.thumb_lead < 1.0:
            raise ValueError(f"thumb_lead {self.thumb_lead} is outside [0, 1): the fingers would never close")


DEFAULT_PLAN = GraspPlanParams()


@dataclass(frozen=True)
class HandPose:
    """x = (R, p, q): wrist rotation (world), wrist position (world, metres), finger targets (radians)."""

    R: FloatArray
    p: FloatArray
    q: FloatArray


def finger_targets(hand: HandInfo, table: tuple[tuple[str, float], ...]) -> FloatArray:
    """The hand variant's finger actuator targets, in its actuator order, from a name → value table."""
    values = dict(table)
    return np.array([values[name] for name in hand.finger_actuators])


def grasp_orientation(z: SkillParams, obj: ObjectGeometry) -> FloatArray:
    """Wrist rotation: palm normal against the approach direction, fingers across the long axis.

    Of the two finger directions perpendicular to the long axis, the one pointing toward the approach
    azimuth is used. On a tilted approach that is the one pointing down the palm's slope, so the fingertips
    reach below the far side's widest point. The other one points them up the slope, where on narrow, round
    objects the fingers pressed on the top and pushed the object away.
    """
    u = z.approach_from
    palm_normal = -u
    long_axis = obj.long_horizontal_axis()
    across = np.cross([0.0, 0.0, 1.0], long_axis)
    heading = np.array([math.cos(math.radians(z.azimuth_deg)), math.sin(math.radians(z.azimuth_deg)), 0.0])
    if across @ heading < 0:
        across = -across
    x = across - (across @ palm_normal) * palm_normal
    x /= np.linalg.norm(x)
    y = np.cross(palm_normal, x)
    return np.stack([x, y, palm_normal], axis=1)


def grasp_pose(z: SkillParams, obj: ObjectGeometry, hand: HandInfo, plan: GraspPlanParams = DEFAULT_PLAN) -> HandPose:
    """xg: the wrist pose whose grasp site sits over the object, palm just into its top, fingers open."""
    R = grasp_orientation(z, obj)
    u = z.approach_from
    half_width = obj.support(R[:, 0])
    toward_wrist = plan.wrist_offset_m + plan.wrist_offset_per_width * half_width
    # The object sits toward the wrist (−x) and the thumb (−y) of the grasp site.
    site = obj.centre + R @ np.array([toward_wrist, plan.thumb_offset_m, 0.0])
    site = site + u * (obj.support(u) + plan.site_depth_m)
    return HandPose(R=R, p=site - R @ GRASP_SITE_IN_WRIST_M, q=finger_targets(hand, plan.preshape))


def pre_grasp_pose(z: SkillParams, xg: HandPose) -> HandPose:
    """x0: the grasp pose backed off along the approach direction by the stand-off distance."""
    return HandPose(R=xg.R, p=xg.p + z.standoff_m * z.approach_from, q=xg.q)


class ReferenceTrajectory:
    """ξ_t for control steps t = 0 … n_steps − 1: approach, close, lift, hold.

    :param x0: pre-grasp pose (start of the approach).
    :param xg: grasp pose (end of the approach, fingers still open).
    :param q_closed: finger targets at the end of the close phase, radians.
    :param timing: phase durations (seconds) at the control rate, and the lift height (metres).
    :param lead: per finger actuator, the fraction of the close phase it starts late (0: at once); each
        closes over the remaining ``1 − max(lead)`` of the phase, so all have closed when the lift starts.
    """

    PHASES = ("approach", "close", "lift", "hold")

    def __init__(
        self, x0: HandPose, xg: HandPose, q_closed: FloatArray, timing: SkillTiming, lead: FloatArray | None = None
    ) -> None:
        self.x0, self.xg, self.q_closed = x0, xg, q_closed
        self.timing = timing
        self.lead = np.zeros_like(q_closed) if lead is None else lead
        self.phase_steps = timing.phase_steps
        self.n_steps = sum(self.phase_steps)
        self._poses = [self._pose(t) for t in range(self.n_steps)]

    def phase(self, t: int) -> str:
        edge = 0
        for name, n in zip(self.PHASES, self.phase_steps, strict=True):
            edge += n
            if t < edge:
                return name
        return self.PHASES[-1]

    def __len__(self) -> int:
        return self.n_steps

    @property
    def lift_start(self) -> int:
        """The first control step of the lift."""
        return self.phase_steps[0] + self.phase_steps[1]

    def __call__(self, t: int) -> HandPose:
        """ξ_t; clamps t to the last step."""
        return self._poses[min(max(t, 0), self.n_steps - 1)]

    def _pose(self, t: int) -> HandPose:
        n_app, n_close, _, _ = self.phase_steps
        x0, xg = self.x0, self.xg
        if t < n_app:
            s = (t + 1) / n_app
            return HandPose(R=slerp_matrix(x0.R, xg.R, s), p=(1 - s) * x0.p + s * xg.p, q=(1 - s) * x0.q + s * xg.q)
        t -= n_app
        if t < n_close:
            span = 1.0 - float(np.max(self.lead))
            w = np.clip(((t + 1) / n_close - self.lead) / span, 0.0, 1.0)
            return HandPose(R=xg.R, p=xg.p, q=(1 - w) * xg.q + w * self.q_closed)
        t -= n_close
        lift = np.array([0.0, 0.0, self.timing.lift_fraction(t) * self.timing.lift_height_m])
        return HandPose(R=xg.R, p=xg.p + lift, q=self.q_closed)


def plan_reference(
    z: SkillParams,
    obj: ObjectGeometry,
    hand: HandInfo,
    timing: SkillTiming,
    plan: GraspPlanParams = DEFAULT_PLAN,
) -> ReferenceTrajectory:
    """ξ(z, o): the reference trajectory for skill parameters z and the settled object o."""
    xg = grasp_pose(z, obj, hand, plan)
    # The thumb starts at once, the fingers ``thumb_lead`` of the close phase later.
    lead = np.where(hand.thumb_actuator_mask, 0.0, plan.thumb_lead)
    return ReferenceTrajectory(pre_grasp_pose(z, xg), xg, finger_targets(hand, plan.closed), timing, lead)
