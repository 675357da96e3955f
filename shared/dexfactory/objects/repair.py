"""Making a mesh fit to simulate: the repairs that are safe (merging duplicate vertices, dropping degenerate
and duplicate faces, closing small holes, an outward winding) and a refusal, saying why, where none is."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

#: A solid smaller than this (m³, 0.1 cm³) is no object: a flat sheet or a file in the wrong units.
MIN_VOLUME_M3 = 1e-7


class MeshRepairError(ValueError):
    """The mesh cannot be made a closed solid safely; the message says what is wrong with it."""


@dataclass(frozen=True)
class MeshRepair:
    """:param watertight_before: whether the file's mesh was closed as read (its duplicate vertices merged).
    :param actions: what was changed, in words ("merged 120 duplicate vertices")."""

    watertight_before: bool
    actions: tuple[str, ...]

    def to_dict(self) -> dict[str, object]:
        return {"watertight_before": self.watertight_before, "actions": list(self.actions)}


def repair_mesh(mesh: trimesh.Trimesh, name: str) -> tuple[trimesh.Trimesh, MeshRepair]:
    """A closed, outward-wound copy of ``mesh`` and what was done to it; ``MeshRepairError`` when it stays open
    or encloses no volume."""
    mesh = mesh.copy()
    actions: list[str] = []
    vertices = len(mesh.vertices)
    mesh.merge_vertices()
    if len(mesh.vertices) < vertices:
        actions.append(f"merged {vertices - len(mesh.vertices)} duplicate vertices")
    # Closed once its corners are shared: an STL repeats each corner in every triangle, and is still closed.
    watertight_before = bool(mesh.is_watertight)
    unique = np.zeros(len(mesh.faces), dtype=bool)
    unique[
        trimesh.grouping.unique_rows(  # type: ignore[no-untyped-call]
            np.sort(mesh.faces, axis=1)
        )[0]
    ] = True
    keep = mesh.nondegenerate_faces(height=1e-9) & unique
    if not keep.all():
        actions.append(f"removed {int((~keep).sum())} degenerate or duplicate faces")
        mesh.update_faces(keep)
        mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise MeshRepairError(f"{name!r}: every face is degenerate (zero area): the mesh encloses nothing")
    if not mesh.is_watertight:
        open_edges = _open_edges(mesh)
        trimesh.repair.fill_holes(mesh)
        if mesh.is_watertight:
            actions.append(f"closed holes bounded by {open_edges} open edges")
        else:
            raise MeshRepairError(
                f"{name!r} is not a closed surface: {_open_edges(mesh)} edges still bound holes after the safe "
                "repairs (small holes are closed; larger ones are not guessed at). Close it in a mesh editor, or "
                "upload it as a point cloud, whose fitted superquadric is then simulated"
            )
    winding = mesh.faces.copy()
    trimesh.repair.fix_normals(mesh)  # type: ignore[no-untyped-call]
    if not np.array_equal(winding, mesh.faces):
        actions.append("made the faces' winding consistent and outward")
    if not mesh.is_volume or mesh.volume < MIN_VOLUME_M3:
        raise MeshRepairError(
            f"{name!r} encloses {max(float(mesh.volume), 0.0) * 1e6:.4g} cm³: a solid needs at least "
            f"{MIN_VOLUME_M3 * 1e6:g} cm³ (is it a flat sheet, or in the wrong units?)"
        )
    return mesh, MeshRepair(watertight_before=watertight_before, actions=tuple(actions))


def _open_edges(mesh: trimesh.Trimesh) -> int:
    """Edges used by one face only: the boundaries of holes."""
    return len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))  # type: ignore[no-untyped-call]
