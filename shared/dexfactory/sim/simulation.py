"""One grasp episode's physics: reset to a shape, skill parameters and seed; step at the control rate.

``GraspSimulation`` is the physics under ``GraspTask`` (``dexfactory.sim.grasp_task``), which the rollout
recorder (datasets), the Gymnasium environment (residual RL) and closed-loop evaluation drive. It owns no
policy: ``step`` takes the commanded hand pose (ξ_t plus whatever residual the caller added).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from dexfactory.config import SimConfig
from dexfactory.geometry.contacts import predicted_contact_points
from dexfactory.geometry.mesh_object import GraspedObject
from dexfactory.geometry.object_geometry import ObjectGeometry
from dexfactory.geometry.transforms import matrix_from_quat, quat_from_matrix
from dexfactory.sim import randomization
from dexfactory.sim.randomization import RandomizationDraw
from dexfactory.sim.scene import HIDDEN_POS_M, Scene, SceneCache
from dexfactory.sim.wrist_motion import WristMotion
from dexfactory.skill.params import SkillParams
from dexfactory.skill.reference_trajectory import (
    DEFAULT_PLAN,
    GraspPlanParams,
    HandPose,
    ReferenceTrajectory,
    finger_targets,
    plan_reference,
)

FloatArray = NDArray[np.float64]

SETTLE_MAX_S = 1.0
SETTLE_SPEED_M_S = 0.005
#: What ``shown_state`` holds: enough to recompute every position a camera sees.
SHOWN_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


@dataclass
class ContactReading:
    """Fingertip–object contacts at one instant. Forces in newtons, world frame, on the object."""

    touching: NDArray[np.bool_]  # (n_fingers,)
    force: FloatArray  # (n_fingers, 3) summed contact force each fingertip applies to the object
    penetration_m: float = 0.0  # the deepest any part of the hand is inside the object, metres

    @property
    def force_direction(self) -> FloatArray:
        norm = np.linalg.norm(self.force, axis=1, keepdims=True)
        result: FloatArray = np.where(norm > 1e-9, self.force / np.maximum(norm, 1e-9), 0.0)
        return result


class GraspSimulation:
    """Physics for one episode at a time; reuses compiled scenes across episodes."""

    def __init__(
        self,
        config: SimConfig | None = None,
        cache: SceneCache | None = None,
        plan: GraspPlanParams = DEFAULT_PLAN,
    ) -> None:
        self.config = config or SimConfig()
        self.plan = plan
        self.cache = cache or SceneCache()
        self.scene: Scene | None = None
        self.data: mujoco.MjData | None = None
        self.trajectory: ReferenceTrajectory | None = None
        self.draw: RandomizationDraw | None = None
        self.shape: GraspedObject | None = None
        self.skill: SkillParams | None = None
        self.t = 0
        self.rest_height_m = 0.0
        self.contact_points_object: FloatArray = np.zeros((0, 3))
        self._force6 = np.zeros(6)
        self._shown = np.zeros(0)
        #: The wrist target as the arm moves it (the mocap body follows it).
        self.wrist = WristMotion(self.config.scene.wrist_motion)

    # ------------------------------------------------------------------ episode lifecycle
    def load(self, shape: GraspedObject) -> Scene:
        scene = self.cache.get(shape, self.config.scene)
        self.scene = scene
        self.data = scene.data
        return scene

    def reset(self, shape: GraspedObject, skill: SkillParams, rng: np.random.Generator) -> ReferenceTrajectory:
        """Build (or reuse) the scene, randomize it, let the object settle, plan ξ, put the hand at x0."""
        scene = self.load(shape)
        m, d, idx = scene.model, self.data, scene.index
        assert d is not None
        mujoco.mj_resetData(m, d)
        self.draw = randomization.draw(self.config.randomization, self.config.scene.object_density_kg_m3, rng)
        randomization.apply_physics(scene, self.draw)
        randomization.apply_appearance(scene, self.draw)
        randomization.place_object(scene, d, self.draw)
        hand = idx.hand
        preshape = finger_targets(hand, self.plan.preshape)
        self._set_wrist(np.eye(3), HIDDEN_POS_M, teleport=True)
        self._set_fingers(preshape, teleport=True)
        self._settle()

        R_obj = matrix_from_quat(d.xquat[idx.object_body])
        centre = d.xpos[idx.object_body].copy()
        geometry = ObjectGeometry(centre=centre, rotation=R_obj, vertices=shape.mesh.vertices @ R_obj.T + centre)
        self.rest_height_m = float(centre[2])
        self.shape, self.skill = shape, skill
        self.trajectory = plan_reference(skill, geometry, hand, self.config.timing, self.plan)
        x0 = self.trajectory.x0
        self._set_wrist(x0.R, x0.p, teleport=True)
        self._set_fingers(x0.q, teleport=True)
        mujoco.mj_forward(m, d)
        self._shown = np.zeros(mujoco.mj_stateSize(m, SHOWN_STATE))
        mujoco.mj_getState(m, d, self._shown, SHOWN_STATE)
        # Desired fingertip contacts, fixed in the object frame for the whole episode.
        xg = self.trajectory.xg
        self.contact_points_object = (predicted_contact_points(shape, geometry, xg.R, hand.n_fingers) - centre) @ R_obj
        self.t = 0
        return self.trajectory

    def step(self, command: HandPose) -> None:
        """Move toward the commanded hand pose for one control period (``config.substeps`` physics steps):
        finger targets at once, the wrist target along the arm's limited motion (``wrist_motion``)."""
        assert self.scene is not None and self.data is not None
        m, d = self.scene.model, self.data
        self._set_fingers(command.q, teleport=False)
        left = self.config.substeps
        for n in self.wrist_updates():
            self.wrist.advance(command.R, command.p, n * m.opt.timestep, left * m.opt.timestep)
            self._set_wrist(self.wrist.R, self.wrist.p, teleport=False)
            left -= n
            if left:
                mujoco.mj_step(m, d, nstep=n)
                continue
            # A step leaves the positions of the state before its last physics step in the data (MuJoCo
            # integrates after computing them): keep that state, which is what a camera sees now.
            if n > 1:
                mujoco.mj_step(m, d, nstep=n - 1)
            mujoco.mj_getState(m, d, self._shown, SHOWN_STATE)
            mujoco.mj_step(m, d)
        self.t += 1

    def wrist_updates(self) -> list[int]:
        """Physics steps between the wrist target's updates over one control period (they sum to
        ``config.substeps``)."""
        period = self.config.substeps
        chunk = max(
            1, min(period, round(1.0 / (self.config.scene.wrist_motion.update_hz * self.config.scene.timestep_s)))
        )
        return [chunk] * (period // chunk) + ([period % chunk] if period % chunk else [])

    @property
    def done(self) -> bool:
        return self.trajectory is not None and self.t >= len(self.trajectory)

    def shown_state(self) -> FloatArray:
        """The physics state whose positions the data holds now (what a camera would see), a copy."""
        return self._shown.copy()

    def show(self, state: FloatArray) -> None:
        """Put the data at a state from ``shown_state``, positions computed, so it renders as it did then.
        The episode cannot go on from here: ``reset`` first."""
        assert self.scene is not None and self.data is not None
        mujoco.mj_setState(self.scene.model, self.data, state, SHOWN_STATE)
        mujoco.mj_forward(self.scene.model, self.data)

    # ------------------------------------------------------------------ state readers
    @property
    def wrist_pose(self) -> tuple[FloatArray, FloatArray]:
        """Measured wrist (R, p) in the world frame."""
        assert self.scene is not None and self.data is not None
        b = self.scene.index.wrist_body
        return self.data.xmat[b].reshape(3, 3).copy(), self.data.xpos[b].copy()

    @property
    def object_pose(self) -> tuple[FloatArray, FloatArray]:
        assert self.scene is not None and self.data is not None
        b = self.scene.index.object_body
        return self.data.xmat[b].reshape(3, 3).copy(), self.data.xpos[b].copy()

    @property
    def object_lift_m(self) -> float:
        """Height of the object's centre above where it rested before the grasp, metres."""
        return float(self.object_pose[1][2] - self.rest_height_m)

    def fingertip_positions(self) -> FloatArray:
        assert self.scene is not None and self.data is not None
        result: FloatArray = self.data.xpos[self.scene.index.fingertip_bodies].copy()
        return result

    def contact_points_world(self) -> FloatArray:
        R, p = self.object_pose
        result: FloatArray = self.contact_points_object @ R.T + p
        return result

    def finger_joint_positions(self) -> FloatArray:
        """All hand joint angles except the two held wrist joints, radians."""
        assert self.scene is not None and self.data is not None
        result: FloatArray = self.data.qpos[self.scene.index.hand_joint_qpos[2:]].copy()
        return result

    def hand_joint_positions(self) -> FloatArray:
        assert self.scene is not None and self.data is not None
        result: FloatArray = self.data.qpos[self.scene.index.hand_joint_qpos].copy()
        return result

    def finger_torques(self) -> FloatArray:
        """Actuator torque on one joint per finger (FF3/MF3/RF3/(LF3)/TH2), N·m."""
        assert self.scene is not None and self.data is not None
        result: FloatArray = self.data.qfrc_actuator[self.scene.index.torque_dofs].copy()
        return result

    def contacts(self) -> ContactReading:
        assert self.scene is not None and self.data is not None
        m, d, idx = self.scene.model, self.data, self.scene.index
        n = idx.hand.n_fingers
        touching = np.zeros(n, dtype=bool)
        force = np.zeros((n, 3))
        penetration = 0.0
        ncon = d.ncon
        if ncon:
            geoms = d.contact.geom[:ncon]
            on_object = idx.object_collides[geoms]
            for i in np.nonzero(on_object[:, 0] | on_object[:, 1])[0]:
                g1, g2 = int(geoms[i, 0]), int(geoms[i, 1])
                other = g1 if on_object[i, 1] else g2
                if not idx.hand_geom[other]:
                    continue
                penetration = max(penetration, -float(d.contact.dist[i]))
                tip = int(idx.geom_fingertip[other])
                if tip < 0:
                    continue
                touching[tip] = True
                mujoco.mj_contactForce(m, d, int(i), self._force6)
                frame = d.contact.frame[i].reshape(3, 3)
                f_world = frame.T @ self._force6[:3]
                # The force acts on geom2 along the contact normal (which points from geom1 to geom2).
                force[tip] += f_world if on_object[i, 1] else -f_world
        return ContactReading(touching=touching, force=force, penetration_m=penetration)

    # ------------------------------------------------------------------ internals
    def _set_wrist(self, R: FloatArray, p: FloatArray, *, teleport: bool) -> None:
        assert self.scene is not None and self.data is not None
        d, idx = self.data, self.scene.index
        q = quat_from_matrix(R)
        d.mocap_pos[idx.mocap] = p
        d.mocap_quat[idx.mocap] = q
        if teleport:
            self.wrist.reset(R, p)
            d.qpos[idx.wrist_qpos : idx.wrist_qpos + 3] = p
            d.qpos[idx.wrist_qpos + 3 : idx.wrist_qpos + 7] = q
            d.qvel[idx.wrist_dof : idx.wrist_dof + 6] = 0.0

    def clip_finger_targets(self, q: FloatArray) -> FloatArray:
        """Finger targets limited to the actuators' control ranges (what the hand is actually sent)."""
        assert self.scene is not None
        m, acts = self.scene.model, self.scene.index.finger_actuators
        result: FloatArray = np.clip(q, m.actuator_ctrlrange[acts, 0], m.actuator_ctrlrange[acts, 1])
        return result

    def _set_fingers(self, q: FloatArray, *, teleport: bool) -> None:
        assert self.scene is not None and self.data is not None
        d, idx = self.data, self.scene.index
        d.ctrl[idx.finger_actuators] = self.clip_finger_targets(q)
        d.ctrl[idx.wrist_actuators] = 0.0
        if teleport:
            self._teleport_fingers()

    def _teleport_fingers(self) -> None:
        """Set the joints to their actuator targets (tendon targets split evenly over its two joints)."""
        assert self.scene is not None and self.data is not None
        m, d = self.scene.model, self.data
        for a in range(m.nu):
            target = float(d.ctrl[a])
            if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
                j = int(m.actuator_trnid[a, 0])
                lo, hi = m.jnt_range[j]
                d.qpos[m.jnt_qposadr[j]] = np.clip(target, lo, hi)
            elif m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_TENDON:
                tendon = int(m.actuator_trnid[a, 0])
                adr, num = m.tendon_adr[tendon], m.tendon_num[tendon]
                for w in range(adr, adr + num):
                    j = int(m.wrap_objid[w])
                    lo, hi = m.jnt_range[j]
                    d.qpos[m.jnt_qposadr[j]] = np.clip(target / num, lo, hi)

    def _settle(self) -> None:
        """Let the dropped object come to rest on the table (not recorded)."""
        assert self.scene is not None and self.data is not None
        m, d, idx = self.scene.model, self.data, self.scene.index
        chunk = max(1, round(0.05 / m.opt.timestep))
        for _ in range(max(1, round(SETTLE_MAX_S / (chunk * m.opt.timestep)))):
            mujoco.mj_step(m, d, nstep=chunk)
            v = d.qvel[idx.object_dof : idx.object_dof + 3]
            if np.linalg.norm(v) < SETTLE_SPEED_M_S and d.time > 0.15:
                break
