"""What is measured each control step: the privileged state s_t (for RL) and the observable state ŝ_t
(for the robot's own policy: images plus proprioception).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from dexfactory.geometry.superquadric import ShapeParams
from dexfactory.sim.hand import HAND_INFO, HandVariant, hand_spec
from dexfactory.sim.simulation import ContactReading, GraspSimulation

FloatArray = NDArray[np.float64]


def _rot6(R: FloatArray) -> FloatArray:
    """Continuous 6-D rotation code: the first two columns (Zhou et al. 2019)."""
    return R[:, :2].T.reshape(-1)


def privileged_state(sim: GraspSimulation, contacts: ContactReading) -> NDArray[np.float32]:
    """s_t: hand pose (world), object pose relative to the hand, fingertips in world, hand and object
    frames, the predicted contact points in the hand frame, hand joint angles, fingertip contact flags and
    force directions, and the phase t/T. Lengths in metres, angles in radians.
    """
    R_h, p_h = sim.wrist_pose
    R_o, p_o = sim.object_pose
    tips = sim.fingertip_positions()
    targets = sim.contact_points_world()
    assert sim.trajectory is not None
    parts: list[FloatArray] = [
        p_h, _rot6(R_h),
        R_h.T @ (p_o - p_h), _rot6(R_h.T @ R_o),
        (tips - p_h).reshape(-1),
        ((tips - p_h) @ R_h).reshape(-1),
        ((tips - p_o) @ R_o).reshape(-1),
        ((targets - p_h) @ R_h).reshape(-1),
        sim.hand_joint_positions(),
        contacts.touching.astype(np.float64),
        contacts.force_direction.reshape(-1),
        np.array([min(1.0, sim.t / len(sim.trajectory))]),
    ]  # fmt: skip
    return np.concatenate([np.ravel(p) for p in parts]).astype(np.float32)


def policy_input(privileged: NDArray[np.float32], shape: ShapeParams, with_shape: bool) -> NDArray[np.float32]:
    """What a residual policy reads: s_t, then, for a policy trained with ``shape_in_observation``, the
    shape φ (semi-axes a1, a2, a3 in metres, exponents ε1, ε2). Appended, so s_t keeps its layout."""
    if not with_shape:
        return privileged
    phi = np.array([shape.a1, shape.a2, shape.a3, shape.eps1, shape.eps2], dtype=np.float32)
    return np.concatenate([privileged, phi])


def privileged_state_size(n_fingers: int, n_hand_joints: int) -> int:
    return 3 + 6 + 3 + 6 + 4 * 3 * n_fingers + n_hand_joints + n_fingers + 3 * n_fingers + 1


def proprioception(sim: GraspSimulation) -> NDArray[np.float32]:
    """The robot-observable part of ŝ_t (``observation.state``): wrist position (m) and quaternion
    (w, x, y, z), finger joint angles (rad), one actuator torque per finger (N·m)."""
    from dexfactory.geometry.transforms import quat_from_matrix

    R, p = sim.wrist_pose
    return np.concatenate([p, quat_from_matrix(R), sim.finger_joint_positions(), sim.finger_torques()]).astype(
        np.float32
    )


@lru_cache(maxsize=4)
def feature_names(hand: HandVariant) -> dict[str, list[str]]:
    """Names of the entries of ``observation.state``, ``observation.contacts`` and ``action``, in order."""
    info = HAND_INFO[hand]
    model = hand_spec(hand).compile()
    joints = [model.joint(j).name.removeprefix("rh_") for j in range(model.njnt)][2:]  # without WRJ2, WRJ1
    wrist = ["wrist_x", "wrist_y", "wrist_z", "wrist_qw", "wrist_qx", "wrist_qy", "wrist_qz"]
    torques = [f"torque_{name.removeprefix('rh_')}" for name in info.torque_joints]
    tips = [t.removeprefix("rh_").removesuffix("distal") for t in info.fingertips]
    deltas = ["d_wrist_x", "d_wrist_y", "d_wrist_z", "d_wrist_rx", "d_wrist_ry", "d_wrist_rz"]
    return {
        "observation.state": [*wrist, *joints, *torques],
        "observation.contacts": [f"contact_{t}" for t in tips],
        "action": [*deltas, *[a.removeprefix("rh_A_") for a in info.finger_actuators]],
    }
