"""The Scene record: one building's geometry, albedo and ground truth, in its own (mesh) frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Scene:
    """A preprocessed scene. All lengths in metres, z-up, base at z = 0, footprint centred on x = y = 0, except the
    procedural structures (``structures-*``), which lie off-centre by ``meta["shift_m"]`` (within 7.5 m of the axis).

    Attributes:
        name: unique, human-readable name (file stem or ``houses-train/000123``).
        vertices: [V, 3] float32.
        faces: [F, 3] int32, counter-clockwise seen from outside (outward normals) where the mesh is closed.
        face_albedo: [F] float32 in [0, 1], the grey albedo of each face.
        surface_points: [P, 3] float32, area-weighted samples on the surface (ground truth for accuracy and for the
            per-env coarse surface voxels).
        fine_voxel_size: edge of the fine ground-truth voxels, metres (<= 0.25).
        fine_origin: [3] float32, min corner of the fine voxel lattice.
        fine_dims: [3] int32, lattice size (nx, ny, nz).
        fine_voxels: [S] int64, sorted unique linear keys ``i + nx * (j + ny * k)`` of lattice voxels that hold surface.
        source: where it came from (a path, or ``procedural:<split>:<seed>``).
        meta: free-form facts about the scene (generator spec, dataset layout fields, fitting scale), JSON-safe.
            A scene loaded from a file has ``meta["file_to_scene"] = {"up", "meters_per_unit", "rotation" (3 x 3),
            "scale", "shift" (3)}``: a file vertex ``p`` (scene-graph / USD transforms applied) is at
            ``scale * rotation @ p + shift`` in the scene, so ``p = rotation.T @ (v - shift) / scale``
            (``rotation`` turns the file's up axis into +z; ``scale`` is scene metres per file unit).

    Ground truth leaves out the faces lying in the ground plane (z = 0), which no camera above the ground sees, and,
    for procedural scenes, the pieces of surface buried inside another of the scene's closed bodies.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_albedo: np.ndarray
    surface_points: np.ndarray
    fine_voxel_size: float
    fine_origin: np.ndarray
    fine_dims: np.ndarray
    fine_voxels: np.ndarray
    source: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def bounds(self) -> np.ndarray:
        """[2, 3] float32: min and max corner of the vertices."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)]).astype(np.float32)

    @property
    def num_triangles(self) -> int:
        return int(len(self.faces))
