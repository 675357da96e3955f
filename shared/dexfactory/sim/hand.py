"""The robot hand: the MuJoCo Menagerie Shadow Hand (right), loaded through the real Menagerie loader.

Two variants:

- ``shadow_hand``: the full E3M5 right hand, 24 joints, 20 actuators.
- ``shadow_lite``: four fingers (no little finger), like the seed's Shadow Dexterous Hand Lite, derived
  from the same model with MjSpec by deleting the little finger's bodies, tendon and actuators.

The hand's own wrist joints (WRJ1, WRJ2) are held at zero; the floating wrist in the scene gives the
6-D end-effector pose. Offline machines need ``MENAGERIE_ROOT`` pointing at a local Menagerie copy.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import mujoco

from dexfactory.skill.hand_info import (
    GRASP_SITE_IN_MODEL_M,
    HAND_INFO,
    HAND_VARIANTS,
    LITTLE_FINGER_ACTUATORS,
    WRIST_IN_MODEL_M,
    HandInfo,
    HandVariant,
)

#: The hand's names and frames live with the skill that plans with them; this module re-exports them.
__all__ = [
    "GRASP_SITE_IN_MODEL_M",
    "HAND_INFO",
    "HAND_VARIANTS",
    "WRIST_IN_MODEL_M",
    "HandInfo",
    "HandLoadError",
    "HandVariant",
    "hand_spec",
    "use_visual_lod",
    "visual_lod_mesh",
]


class HandLoadError(RuntimeError):
    """The Menagerie model could not be loaded (usually MENAGERIE_ROOT is unset on an offline machine)."""


def hand_spec(variant: HandVariant) -> mujoco.MjSpec:
    """A fresh, editable MjSpec of the chosen hand variant (the right hand)."""
    if variant not in HAND_INFO:
        raise ValueError(f"unknown hand variant {variant!r}; choose one of {', '.join(HAND_VARIANTS)}")
    import mujoco_menagerie

    try:
        spec = mujoco_menagerie.get("shadow_hand").spec("right_hand")
    except Exception as exc:  # the loader raises several error types (download, checksum, missing files)
        raise HandLoadError(
            f"could not load the Menagerie Shadow Hand ({exc}). On a machine without internet access set "
            "MENAGERIE_ROOT to a local copy of the Menagerie models, e.g. MENAGERIE_ROOT=../shared/menagerie"
        ) from exc
    if variant == "shadow_lite":
        _remove_little_finger(spec)
    return spec


def _remove_little_finger(spec: mujoco.MjSpec) -> None:
    for name in LITTLE_FINGER_ACTUATORS:
        spec.delete(spec.actuator(name))
    spec.delete(spec.tendon("rh_LFJ0"))
    spec.delete(spec.body("rh_lfmetacarpal"))


#: Visual meshes above this many triangles get a decimated copy for rendering: on the CPU (llvmpipe) the
#: hand's 46k visual triangles dominate a frame's cost. Collision geoms keep the originals.
VISUAL_LOD_FACES = 600
#: Thin open shells that quadric decimation tears into a cage; rendered as they are.
KEEP_FULL_DETAIL = frozenset({"forearm_1.obj"})


@lru_cache(maxsize=64)  # one entry per hand mesh file
def visual_lod_mesh(
    file_name: str, max_faces: int = VISUAL_LOD_FACES
) -> tuple[tuple[float, ...], tuple[int, ...]] | None:
    """A decimated copy of one of the hand's OBJ meshes (file units), flattened; None if already small."""
    import mujoco_menagerie
    import trimesh

    root = Path(mujoco_menagerie.get("shadow_hand").path())
    mesh = trimesh.load_mesh(root / "assets" / file_name)
    assert isinstance(mesh, trimesh.Trimesh)
    if len(mesh.faces) <= max_faces:
        return None
    mesh = mesh.simplify_quadric_decimation(face_count=max_faces)
    return tuple(mesh.vertices.flatten().tolist()), tuple(mesh.faces.flatten().tolist())


def use_visual_lod(spec: mujoco.MjSpec, prefix: str, max_faces: int = VISUAL_LOD_FACES) -> None:
    """Point the hand's visual-only mesh geoms (group 2) at decimated copies of their meshes."""
    copies: dict[str, str] = {}
    for geom in spec.geoms:
        if geom.type != mujoco.mjtGeom.mjGEOM_MESH or geom.group != 2 or not geom.meshname.startswith(prefix):
            continue
        mesh = spec.mesh(geom.meshname)
        if mesh is None or not mesh.file or Path(mesh.file).name in KEEP_FULL_DETAIL:
            continue
        if geom.meshname not in copies:
            lod_mesh = visual_lod_mesh(Path(mesh.file).name, max_faces)
            if lod_mesh is None:
                continue
            verts, faces = lod_mesh
            lod = spec.add_mesh(
                name=geom.meshname + "_lod",
                uservert=list(verts),
                userface=list(faces),
                scale=list(mesh.scale),
            )
            copies[geom.meshname] = lod.name
        geom.meshname = copies[geom.meshname]
