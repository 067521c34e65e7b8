"""Ground truth of a scene: area-weighted surface samples and surface voxel sets (coarse grid and fine lattice)."""

from __future__ import annotations

import numpy as np
import trimesh

from .scene import Scene


def sample_surface(mesh: trimesh.Trimesh, count: int = 100_000, seed: int = 0) -> np.ndarray:
    """[count, 3] float32 area-weighted samples on ``mesh`` (seeded)."""
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points, dtype=np.float32)


def fine_lattice(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fine surface voxels of ``points`` [P, 3]: (origin [3] float32, dims [3] int32, sorted unique keys [S] int64)."""
    origin = (points.min(0) - voxel).astype(np.float32)
    ijk = np.floor((points - origin) / voxel).astype(np.int64)
    dims = (ijk.max(0) + 2).astype(np.int32)
    keys = ijk[:, 0] + dims[0] * (ijk[:, 1] + dims[1] * ijk[:, 2].astype(np.int64))
    return origin, dims, np.unique(keys)


def grid_surface_voxels(points: np.ndarray, lo, hi, res) -> np.ndarray:
    """Sorted unique linear indices ``i + R*(j + R*k)`` of the cells of the grid [lo, hi] with ``res`` cells per axis
    that hold at least one of ``points`` [P, 3]; points outside the grid are dropped."""
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    res = np.broadcast_to(np.asarray(res, np.int64), (3,))
    ijk = np.floor((points - lo) / (hi - lo) * res).astype(np.int64)
    inside = np.all((ijk >= 0) & (ijk < res), axis=1)
    ijk = ijk[inside]
    return np.unique(ijk[:, 0] + res[0] * (ijk[:, 1] + res[1] * ijk[:, 2]))


def scene_from_trimesh(
    mesh: trimesh.Trimesh,
    name: str,
    face_albedo: np.ndarray | None = None,
    num_samples: int = 100_000,
    fine_voxel_size: float = 0.25,
    seed: int = 0,
    source: str = "",
) -> Scene:
    """Build a Scene from a mesh that is already in the scene frame (metres, z-up). Albedo defaults to 0.7."""
    faces = np.asarray(mesh.faces, dtype=np.int32)
    albedo = np.full(len(faces), 0.7, np.float32) if face_albedo is None else np.asarray(face_albedo, np.float32)
    points = sample_surface(mesh, num_samples, seed)
    origin, dims, keys = fine_lattice(points, fine_voxel_size)
    return Scene(
        name=name,
        vertices=np.asarray(mesh.vertices, dtype=np.float32),
        faces=faces,
        face_albedo=albedo,
        surface_points=points,
        fine_voxel_size=float(fine_voxel_size),
        fine_origin=origin,
        fine_dims=dims,
        fine_voxels=keys,
        source=source,
    )
