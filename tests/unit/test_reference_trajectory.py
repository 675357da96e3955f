"""The reference grasp: which way the palm faces and the fingers point, and the order the fingers close in."""

import itertools

import numpy as np
import pytest
from dexfactory.geometry.object_geometry import ObjectGeometry
from dexfactory.skill.hand_info import HAND_INFO
from dexfactory.skill.params import SkillParams
from dexfactory.skill.reference_trajectory import GraspPlanParams, grasp_orientation, plan_reference
from dexfactory.skill.timing import SkillTiming

#: A 12 × 5 × 4 cm box lying on the table, its long axis along world x.
HALF_EXTENTS_M = (0.06, 0.025, 0.02)
CENTRE_M = np.array([0.0, 0.0, 0.02])
BOX = ObjectGeometry(
    centre=CENTRE_M,
    rotation=np.eye(3),
    vertices=CENTRE_M + np.array(list(itertools.product(*[(-h, h) for h in HALF_EXTENTS_M]))),
)


@pytest.mark.parametrize("azimuth_deg", [-150.0, -60.0, 20.0, 100.0])
def test_on_a_tilted_approach_the_fingers_point_down_the_palms_slope(azimuth_deg: float) -> None:
    z = SkillParams(elevation_deg=70.0, azimuth_deg=azimuth_deg)
    R = grasp_orientation(z, BOX)
    fingers, thumb_to_little, palm_normal = R[:, 0], R[:, 1], R[:, 2]
    np.testing.assert_allclose(palm_normal, -z.approach_from, atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    # They curl in a plane through the box's short horizontal axis (world y), so they close over its short side.
    assert abs(thumb_to_little @ [0.0, 1.0, 0.0]) < 1e-9
    # Down the slope: the fingertips reach below the far side's widest point instead of pressing on its top.
    assert fingers[2] < -0.1


def test_a_vertical_approach_keeps_the_fingers_level() -> None:
    R = grasp_orientation(SkillParams(elevation_deg=90.0, azimuth_deg=0.0), BOX)
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, -1.0], atol=1e-12)
    assert abs(R[2, 0]) < 1e-9 and abs(R[0, 0]) < 1e-9


def test_the_thumb_closes_ahead_of_the_fingers() -> None:
    hand = HAND_INFO["shadow_hand"]
    xi = plan_reference(SkillParams(elevation_deg=90.0, azimuth_deg=0.0), BOX, hand, SkillTiming())
    thumb = hand.thumb_actuator_mask
    first_close, last_close = xi.phase_steps[0], xi.lift_start - 1
    assert xi.phase(first_close) == "close" and xi.phase(last_close) == "close"
    preshape, closed, q = xi.xg.q, xi.q_closed, xi(first_close).q
    moved = np.abs(q - preshape) > 1e-9
    # Where preshape and closed targets differ, only the thumb has started to move at the first close step.
    differs = np.abs(closed - preshape) > 1e-9
    assert moved[differs & thumb].all() and not moved[~thumb].any()
    # The thumb has closed before the fingers have; all have when the lift starts.
    thumb_done = next(t for t in range(first_close, xi.lift_start) if np.allclose(xi(t).q[thumb], closed[thumb]))
    assert not np.allclose(xi(thumb_done).q[~thumb], closed[~thumb])
    np.testing.assert_allclose(xi(last_close).q, closed)
    np.testing.assert_allclose(xi(xi.lift_start).q, closed)


@pytest.mark.parametrize("thumb_lead", [-0.1, 1.0])
def test_a_thumb_lead_that_leaves_the_fingers_no_time_is_refused(thumb_lead: float) -> None:
    with pytest.raises(ValueError, match=r"outside \[0, 1\)"):
        GraspPlanParams(thumb_lead=thumb_lead)
