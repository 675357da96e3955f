"""What is measured each control step: the privileged state s_t (for RL) and the observable state ŝ_t
(for the robot's own policy: images plus proprioception).

The privileged state's layout is declared once, as named blocks (``privileged_blocks``); ``privileged_state``
fills exactly those blocks, in that order, and its size is their total.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from dexfactory.geometry.mesh_object import GraspedObject
from dexfactory.sim.hand import HAND_INFO, HandVariant, hand_spec
from dexfactory.sim.simulation import ContactReading, GraspSimulation

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StateBlock:
    """``size`` consecutive entries of s_t that hold one quantity.

    :param name: the block's name, e.g. ``fingertips_in_hand``.
    :param size: how many entries it has.
    :param what: what it holds, with its frame and units.
    """

    name: str
    size: int
    what: str


@lru_cache(maxsize=8)
def privileged_blocks(n_fingers: int, n_hand_joints: int) -> tuple[StateBlock, ...]:
    """The layout of s_t for a hand with ``n_fingers`` fingertips (thumb last) and ``n_hand_joints`` joints
    (the two wrist joints first). Fingertip blocks are (finger, xyz) row-major."""
    return (
        StateBlock("wrist_position", 3, "wrist position p_h in the world frame, m"),
        StateBlock("wrist_rotation", 6, "wrist orientation R_h in the world frame, 6-D rotation code"),
        StateBlock("object_position_in_hand", 3, "object position relative to the wrist, hand frame, m"),
        StateBlock("object_rotation_in_hand", 6, "object orientation in the hand frame, 6-D rotation code"),
        StateBlock("fingertips_from_wrist", 3 * n_fingers, "fingertips minus wrist position, world axes, m"),
        StateBlock("fingertips_in_hand", 3 * n_fingers, "fingertip positions in the hand frame, m"),
        StateBlock("fingertips_in_object", 3 * n_fingers, "fingertip positions in the object frame, m"),
        StateBlock("contact_targets_in_hand", 3 * n_fingers, "predicted contact points in the hand frame, m"),
        StateBlock("hand_joints", n_hand_joints, "hand joint angles, model order, rad"),
        StateBlock("fingertip_contacts", n_fingers, "fingertip touching the object, 0 or 1"),
        StateBlock("fingertip_force_directions", 3 * n_fingers, "unit contact force direction per fingertip"),
        StateBlock("phase", 1, "t/T: control steps done over the reference trajectory's length, in [0, 1]"),
    )


def privileged_state_size(n_fingers: int, n_hand_joints: int) -> int:
    """Entries of s_t: the total of ``privileged_blocks``."""
    return sum(block.size for block in privileged_blocks(n_fingers, n_hand_joints))


def _rot6(R: FloatArray) -> FloatArray:
    """Continuous 6-D rotation code: the first two columns (Zhou et al. 2019)."""
    return R[:, :2].T.reshape(-1)


def privileged_state(sim: GraspSimulation, contacts: ContactReading) -> NDArray[np.float32]:
    """s_t, laid out as ``privileged_blocks`` says. Lengths in metres, angles in radians."""
    R_h, p_h = sim.wrist_pose
    R_o, p_o = sim.object_pose
    tips = sim.fingertip_positions()
    targets = sim.contact_points_world()
    joints = sim.hand_joint_positions()
    assert sim.trajectory is not None
    values: dict[str, FloatArray] = {
        "wrist_position": p_h,
        "wrist_rotation": _rot6(R_h),
        "object_position_in_hand": R_h.T @ (p_o - p_h),
        "object_rotation_in_hand": _rot6(R_h.T @ R_o),
        "fingertips_from_wrist": tips - p_h,
        "fingertips_in_hand": (tips - p_h) @ R_h,
        "fingertips_in_object": (tips - p_o) @ R_o,
        "contact_targets_in_hand": (targets - p_h) @ R_h,
        "hand_joints": joints,
        "fingertip_contacts": contacts.touching.astype(np.float64),
        "fingertip_force_directions": contacts.force_direction,
        "phase": np.array([min(1.0, sim.t / len(sim.trajectory))]),
    }
    parts = []
    for block in privileged_blocks(len(tips), len(joints)):
        part = np.ravel(values[block.name])
        if part.size != block.size:
            raise ValueError(f"privileged state block {block.name!r} has {part.size} entries, declared {block.size}")
        parts.append(part)
    return np.concatenate(parts).astype(np.float32)


def policy_input(privileged: NDArray[np.float32], shape: GraspedObject, with_shape: bool) -> NDArray[np.float32]:
    """What a residual policy reads: s_t, then, for a policy trained with ``shape_in_observation``, the
    shape φ (semi-axes a1, a2, a3 in metres, exponents ε1, ε2). Appended, so s_t keeps its layout."""
    if not with_shape:
        return privileged
    phi = np.array([shape.a1, shape.a2, shape.a3, shape.eps1, shape.eps2], dtype=np.float32)
    return np.concatenate([privileged, phi])


def proprioception(sim: GraspSimulation) -> NDArray[np.float32]:
    """The robot-observable part of ŝ_t (``observation.state``): wrist position (m) and quaternion
    (w, x, y, z), finger joint angles (rad), one actuator torque per finger (N·m)."""
    from dexfactory.geometry.transforms import quat_from_matrix

    R, p = sim.wrist_pose
    return np.concatenate([p, quat_from_matrix(R), sim.finger_joint_positions(), sim.finger_torques()]).astype(
        np.float32
    )


@lru_cache(maxsize=4)
def hand_joint_names(hand: HandVariant) -> tuple[str, ...]:
    """The hand's joints in model order, without the ``rh_`` prefix; the two wrist joints (WRJ2, WRJ1) first."""
    model = hand_spec(hand).compile()
    return tuple(model.joint(j).name.removeprefix("rh_") for j in range(model.njnt))


@lru_cache(maxsize=4)
def feature_names(hand: HandVariant) -> dict[str, list[str]]:
    """Names of the entries of ``observation.state``, ``observation.contacts`` and ``action``, in order."""
    info = HAND_INFO[hand]
    joints = hand_joint_names(hand)[2:]  # without WRJ2, WRJ1
    wrist = ["wrist_x", "wrist_y", "wrist_z", "wrist_qw", "wrist_qx", "wrist_qy", "wrist_qz"]
    torques = [f"torque_{name.removeprefix('rh_')}" for name in info.torque_joints]
    tips = [t.removeprefix("rh_").removesuffix("distal") for t in info.fingertips]
    deltas = ["d_wrist_x", "d_wrist_y", "d_wrist_z", "d_wrist_rx", "d_wrist_ry", "d_wrist_rz"]
    return {
        "observation.state": [*wrist, *joints, *torques],
        "observation.contacts": [f"contact_{t}" for t in tips],
        "action": [*deltas, *[a.removeprefix("rh_A_") for a in info.finger_actuators]],
    }
