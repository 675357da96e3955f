"""Predicted fingertip contact points: where on the object's surface each fingertip should land.

For the grasp the reference skill makes (fingers curling over the object's far side along the wrist's
x axis, the thumb opposing from the near side), each finger's contact is where a ray through the object's
centre height, at that finger's lateral position, meets the surface from the finger's side.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dexfactory.geometry.mesh_object import GraspedObject
from dexfactory.geometry.object_geometry import ObjectGeometry

FloatArray = NDArray[np.float64]

#: Lateral (wrist y) position of each finger relative to the object's centre in the reference grasp,
#: metres: first, middle, ring, little finger, then the thumb. The object sits
#: ``GraspPlan.thumb_offset_m`` (4.5 cm) toward the thumb.
FINGER_LATERAL_M = (-0.003, 0.019, 0.041, 0.063)
THUMB_LATERAL_M = 0.0
_RAY_START_M = 0.5


def predicted_contact_points(
    shape: GraspedObject, obj: ObjectGeometry, wrist_R: FloatArray, n_fingers: int
) -> FloatArray:
    """World positions (n_fingers, 3) of the desired contacts, fingers first and the thumb last.

    :param shape: the object's superquadric.
    :param obj: its settled pose (centre and rotation, world frame).
    :param wrist_R: the grasp pose's wrist rotation (x: finger direction, y: toward the little finger).
    :param n_fingers: fingertips of the hand variant, thumb included (5 full hand, 4 Lite).
    """
    R_obj = obj.rotation
    x_h, y_h = wrist_R[:, 0], wrist_R[:, 1]
    half_width = obj.support(y_h)
    half_width_neg = obj.support(-y_h)
    laterals = [*FINGER_LATERAL_M[: n_fingers - 1], THUMB_LATERAL_M]
    sides = [1.0] * (n_fingers - 1) + [-1.0]
    points = []
    for lateral, side in zip(laterals, sides, strict=True):
        lateral = float(np.clip(lateral, -0.8 * half_width_neg, 0.8 * half_width))
        direction = R_obj.T @ (-side * x_h)
        for _ in range(8):  # narrow chords near the rim can be missed: move the ray toward the centre
            origin = R_obj.T @ (lateral * y_h + side * _RAY_START_M * x_h)
            try:
                surface = shape.ray_surface(origin, direction, max_range_m=2 * _RAY_START_M)
                break
            except ValueError:
                lateral *= 0.5
        else:
            surface = shape.ray_surface(R_obj.T @ (side * _RAY_START_M * x_h), direction, 2 * _RAY_START_M)
        points.append(R_obj @ surface + obj.centre)
    return np.asarray(points)
