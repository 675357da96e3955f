"""The grasp scene: a table, the Shadow Hand on a floating wrist, one superquadric object, cameras, lights.

Composed with MjSpec (the Menagerie hand is attached, not edited as XML). The wrist is a free body welded
to a mocap body: moving the mocap target moves the hand with finite, physical forces. Every hand body has
gravity compensation, so the weld only carries the dynamics.

World frame: z up, the table top at z = 0, the object nominally at the origin. Compiling a scene costs
tens of milliseconds, so compiled models are cached per (shape, scene config); everything a domain
randomization draw changes (object pose, colours, textures, lights, camera pose) is written into the
compiled model or the state per episode, never recompiled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from dexfactory.config import CAMERA_NAMES, SceneConfig
from dexfactory.geometry.mesh_object import GraspedObject, MeshObject
from dexfactory.geometry.transforms import look_at, quat_from_matrix
from dexfactory.lru import LRUCache
from dexfactory.sim.hand import HAND_INFO, WRIST_IN_MODEL_M, HandInfo, hand_spec, use_visual_lod

FloatArray = NDArray[np.float64]

TABLE_HALF_SIZE_M = (0.45, 0.45, 0.02)
#: The seed's fixed stereo camera: a rig in front of and above the table; "left" is the eye it recorded.
STEREO_CENTRE_M = np.array([0.50, -0.42, 0.50])
STEREO_TARGET_M = np.array([0.0, 0.0, 0.06])
STEREO_BASELINE_M = 0.06
CAMERA_FOVY_DEG = 45.0
NOMINAL_OBJECT_RGBA = (0.80, 0.32, 0.20, 1.0)
NOMINAL_TABLE_RGBA = (0.62, 0.50, 0.38, 1.0)
OBJECT_MATERIALS = ("object_plain", "object_checker", "object_noise")
HAND_PREFIX = "hand/"  # names of the attached Menagerie hand
HIDDEN_POS_M = np.array([0.0, 0.0, 0.6])  # where the wrist waits at compile time
WELD_SOLREF = (0.01, 1.0)
#: The object is compiled at this density; each episode scales its mass and inertia to the drawn one.
REFERENCE_DENSITY_KG_M3 = 1000.0


def _camera_poses() -> dict[str, tuple[FloatArray, FloatArray]]:
    R = look_at(STEREO_CENTRE_M, STEREO_TARGET_M)
    right_axis = R[:, 0]
    overview_eye = np.array([0.55, 0.30, 0.45])
    closeup_eye = np.array([0.20, -0.20, 0.17])
    return {
        "left": (STEREO_CENTRE_M - 0.5 * STEREO_BASELINE_M * right_axis, R),
        "right": (STEREO_CENTRE_M + 0.5 * STEREO_BASELINE_M * right_axis, R),
        "overview": (overview_eye, look_at(overview_eye, np.array([0.0, 0.0, 0.08]))),
        "closeup": (closeup_eye, look_at(closeup_eye, np.array([0.0, 0.0, 0.05]))),
    }


CAMERA_POSES = _camera_poses()


def build_spec(shape: GraspedObject, config: SceneConfig, *, visual_lod: bool = True) -> mujoco.MjSpec:
    """The scene as an MjSpec (not compiled), the object at ``REFERENCE_DENSITY_KG_M3``.

    The table has the higher contact priority, so its friction (and contact dimension) is the one of every
    contact on it: ``config.table_friction`` is the object–table friction. The object's priority over the
    hand makes ``config.object_friction`` the hand–object friction.
    """
    spec = mujoco.MjSpec()
    spec.modelname = "dexfactory_grasp"
    spec.option.timestep = config.timestep_s
    # Attaching drops the hand's own <option>; set what its contacts were tuned for.
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.visual.global_.offwidth = 1024
    spec.visual.global_.offheight = 1024
    spec.visual.quality.shadowsize = 1024
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.35, 0.35, 0.35]

    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        width=64,
        height=384,
        rgb1=[0.55, 0.65, 0.75],
        rgb2=[0.1, 0.1, 0.12],
    )
    spec.add_texture(
        name="checker",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        width=64,
        height=64,
        rgb1=[1.0, 1.0, 1.0],
        rgb2=[0.55, 0.55, 0.55],
    )
    spec.add_texture(
        name="noise",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
        mark=mujoco.mjtMark.mjMARK_RANDOM,
        random=0.25,
        width=64,
        height=64,
        rgb1=[1.0, 1.0, 1.0],
        markrgb=[0.3, 0.3, 0.3],
    )
    spec.add_texture(
        name="wood",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        width=64,
        height=64,
        rgb1=[1.0, 1.0, 1.0],
        rgb2=[0.8, 0.8, 0.8],
    )
    spec.add_material(name="object_plain", rgba=list(NOMINAL_OBJECT_RGBA), specular=0.3)
    spec.add_material(
        name="object_checker",
        rgba=list(NOMINAL_OBJECT_RGBA),
        texrepeat=[4, 4],
        textures=["", "checker"],
        specular=0.3,
    )
    spec.add_material(name="object_noise", rgba=list(NOMINAL_OBJECT_RGBA), textures=["", "noise"], specular=0.3)
    spec.add_material(name="table", rgba=list(NOMINAL_TABLE_RGBA), textures=["", "wood"], texrepeat=[2, 2])

    world = spec.worldbody
    world.add_light(
        name="key",
        pos=[0.3, -0.3, 1.2],
        dir=[-0.25, 0.25, -1.0],
        diffuse=[0.7, 0.7, 0.7],
        specular=[0.2, 0.2, 0.2],
        castshadow=True,
    )
    world.add_light(
        name="fill",
        pos=[-0.4, 0.4, 1.0],
        dir=[0.4, -0.4, -1.0],
        diffuse=[0.35, 0.35, 0.35],
        specular=[0.0, 0.0, 0.0],
        castshadow=False,
    )
    hx, hy, hz = TABLE_HALF_SIZE_M
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, hz],
        pos=[0, 0, -hz],
        material="table",
        condim=config.contact_dims,
        priority=2,
        friction=[config.table_friction, 0.005, 0.0001],
    )
    for name, (eye, R) in CAMERA_POSES.items():
        world.add_camera(name=name, pos=eye.tolist(), quat=quat_from_matrix(R).tolist(), fovy=CAMERA_FOVY_DEG)

    mesh = shape.mesh
    object_mesh = spec.add_mesh(
        name="object_mesh", uservert=mesh.vertices.flatten().tolist(), userface=mesh.faces.flatten().tolist()
    )
    obj = world.add_body(name="object", pos=[0.0, 0.0, shape.a3 + 0.01])
    obj.add_freejoint(name="object_free")
    contact = dict(condim=config.contact_dims, priority=1, friction=[config.object_friction, 0.01, 0.003])
    if isinstance(shape, MeshObject):
        contact["friction"] = [shape.friction, 0.01, 0.003]  # its own, as its tenant gave it
        # Seen as its mesh, colliding through its convex parts (MuJoCo collides a mesh as its hull), weighed
        # as the closed mesh (the parts overlap).
        obj.add_geom(name="object", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="object_mesh", material="object_plain",
                     contype=0, conaffinity=0, density=0.0)  # fmt: skip
        for i, part in enumerate(shape.parts):
            name = f"object_part{i}"
            spec.add_mesh(name=name, uservert=part.vertices.flatten().tolist(), userface=part.faces.flatten().tolist())
            obj.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, group=3, density=0.0, **contact)
        solid = mesh.copy()
        solid.density = REFERENCE_DENSITY_KG_M3
        obj.explicitinertial = True
        obj.mass = float(solid.mass)
        obj.ipos = [float(v) for v in solid.center_mass]
        obj.fullinertia = [
            float(solid.moment_inertia[i, j]) for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
        ]
    else:
        if config.object_hull_vertices is not None:
            object_mesh.maxhullvert = config.object_hull_vertices
        obj.add_geom(name="object", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="object_mesh",
                     density=REFERENCE_DENSITY_KG_M3, material="object_plain", **contact)  # fmt: skip

    # Floating wrist: its frame is the wrist frame (x fingers, z palm normal), origin at the hand's wrist.
    wrist = world.add_body(name="wrist", pos=HIDDEN_POS_M.tolist(), gravcomp=1.0)
    wrist.add_freejoint(name="wrist_free")
    wrist.add_geom(
        name="wrist_mass",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[0.01],
        contype=0,
        conaffinity=0,
        group=4,
        mass=0.05,
    )
    mount = wrist.add_frame(pos=(-WRIST_IN_MODEL_M).tolist())
    child = hand_spec(config.hand)
    mount.attach_body(child.body("rh_forearm"), HAND_PREFIX, "")
    for body in spec.bodies:
        if body.name.startswith(HAND_PREFIX):
            body.gravcomp = 1.0
    if visual_lod:
        use_visual_lod(spec, HAND_PREFIX)
    world.add_body(name="wrist_target", mocap=True, pos=HIDDEN_POS_M.tolist())
    spec.add_equality(
        name="wrist_weld",
        type=mujoco.mjtEq.mjEQ_WELD,
        name1="wrist",
        name2="wrist_target",
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        solref=list(WELD_SOLREF),
    )
    return spec


@dataclass
class SceneIndex:
    """Ids into a compiled scene model that the simulation reads every step."""

    hand: HandInfo
    object_body: int
    object_geom: int  # the geom the object is rendered as
    #: For every geom, whether the object collides through it (a superquadric's one geom; a mesh's parts).
    object_collides: NDArray[np.bool_]
    object_qpos: int  # address of the object's free joint in qpos (7 values)
    object_dof: int
    wrist_body: int
    wrist_qpos: int
    wrist_dof: int
    mocap: int
    table_geom: int
    fingertip_bodies: NDArray[np.int64]
    finger_actuators: NDArray[np.int64]
    wrist_actuators: NDArray[np.int64]
    torque_dofs: NDArray[np.int64]
    hand_joint_qpos: NDArray[np.int64]  # qpos addresses of all hand joints
    cameras: dict[str, int]
    lights: tuple[int, int]
    object_materials: NDArray[np.int64]
    table_material: int
    #: For every geom, which fingertip it belongs to (−1: none), to classify contacts quickly.
    geom_fingertip: NDArray[np.int64] = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    hand_geom: NDArray[np.bool_] = field(repr=False, default_factory=lambda: np.zeros(0, bool))

    @classmethod
    def of(cls, model: mujoco.MjModel, hand: HandInfo) -> SceneIndex:
        def lookup(kind: mujoco.mjtObj, name: str) -> int:
            i = int(mujoco.mj_name2id(model, kind, name))
            if i < 0:
                i = int(mujoco.mj_name2id(model, kind, HAND_PREFIX + name))
            if i < 0:
                raise KeyError(f"{name!r} not found in the scene model")
            return i

        def body(name: str) -> int:
            return lookup(mujoco.mjtObj.mjOBJ_BODY, name)

        def actuator(name: str) -> int:
            return lookup(mujoco.mjtObj.mjOBJ_ACTUATOR, name)

        def joint(name: str) -> int:
            return lookup(mujoco.mjtObj.mjOBJ_JOINT, name)

        tips = np.array([body(n) for n in hand.fingertips])
        geom_fingertip = np.full(model.ngeom, -1, dtype=np.int64)
        for k, b in enumerate(tips):
            geom_fingertip[model.geom_bodyid == b] = k
        hand_bodies = {i for i in range(model.nbody) if model.body(i).name.startswith(HAND_PREFIX)}
        hand_geom = np.array([int(model.geom_bodyid[g]) in hand_bodies for g in range(model.ngeom)])
        hand_joints = [j for j in range(model.njnt) if model.joint(j).name.startswith(HAND_PREFIX)]
        obj_jnt, wrist_jnt = joint("object_free"), joint("wrist_free")
        object_body = body("object")
        object_collides = (model.geom_bodyid == object_body) & (
            (model.geom_contype != 0) | (model.geom_conaffinity != 0)
        )
        return cls(
            hand=hand,
            object_body=object_body,
            object_geom=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object")),
            object_collides=object_collides,
            object_qpos=int(model.jnt_qposadr[obj_jnt]),
            object_dof=int(model.jnt_dofadr[obj_jnt]),
            wrist_body=body("wrist"),
            wrist_qpos=int(model.jnt_qposadr[wrist_jnt]),
            wrist_dof=int(model.jnt_dofadr[wrist_jnt]),
            mocap=int(model.body_mocapid[body("wrist_target")]),
            table_geom=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")),
            fingertip_bodies=tips,
            finger_actuators=np.array([actuator(n) for n in hand.finger_actuators]),
            wrist_actuators=np.array([actuator(n) for n in hand.wrist_actuators]),
            torque_dofs=np.array([int(model.jnt_dofadr[joint(n)]) for n in hand.torque_joints]),
            hand_joint_qpos=np.array([int(model.jnt_qposadr[j]) for j in hand_joints]),
            cameras={n: int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, n)) for n in CAMERA_NAMES},
            lights=(
                int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "key")),
                int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "fill")),
            ),
            object_materials=np.array(
                [int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, n)) for n in OBJECT_MATERIALS]
            ),
            table_material=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "table")),
            geom_fingertip=geom_fingertip,
            hand_geom=hand_geom,
        )


@dataclass
class Scene:
    """A compiled scene for one shape: the model, its ids, and the nominal values randomization perturbs."""

    shape: GraspedObject
    model: mujoco.MjModel
    index: SceneIndex
    nominal_cam_pos: FloatArray
    nominal_cam_quat: FloatArray
    nominal_light_pos: FloatArray
    nominal_light_diffuse: FloatArray
    nominal_object_mass_kg: float
    nominal_object_inertia: FloatArray  # principal moments at REFERENCE_DENSITY_KG_M3, kg·m²
    data: mujoco.MjData = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # One MjData per compiled scene, reused by every episode on it (mj_resetData clears it fully).
        self.data = mujoco.MjData(self.model)


class SceneCache:
    """Compiled scenes by (shape, what of the scene config is compiled in), least recently used evicted."""

    def __init__(self, capacity: int = 64) -> None:
        self._scenes = LRUCache[tuple[object, ...], Scene](capacity)
        self.hits = 0
        self.misses = 0

    def get(self, shape: GraspedObject, config: SceneConfig) -> Scene:
        # What is compiled in (density and wrist motion act per episode: scenes are shared across them).
        key = (
            shape, config.hand, config.timestep_s, config.object_friction, config.table_friction,
            config.contact_dims, config.object_hull_vertices,
        )  # fmt: skip
        scene = self._scenes.get(key)
        if scene is not None:
            self.hits += 1
            return scene
        self.misses += 1
        spec = build_spec(shape, config)
        model = spec.compile()
        body = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object"))
        scene = Scene(
            shape=shape,
            model=model,
            index=SceneIndex.of(model, HAND_INFO[config.hand]),
            nominal_cam_pos=model.cam_pos.copy(),
            nominal_cam_quat=model.cam_quat.copy(),
            nominal_light_pos=model.light_pos.copy(),
            nominal_light_diffuse=model.light_diffuse.copy(),
            nominal_object_mass_kg=float(model.body_mass[body]),
            nominal_object_inertia=model.body_inertia[body].copy(),
        )
        return self._scenes.put(key, scene)
