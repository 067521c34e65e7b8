"""Ground truth of a scene: area-weighted surface samples and surface voxel sets (coarse grid and fine lattice)."""

from __future__ import annotations

from typing import Callable

import numpy as np
import trimesh

from .scene import Scene


def base_faces(mesh: trimesh.Trimesh) -> np.ndarray:
    """[F] bool: faces lying in the lowest horizontal plane of the mesh (the ground at z = 0 once fitted), which no
    camera above the ground can see."""
    v = np.asarray(mesh.vertices, np.float64)
    zmin = v[:, 2].min()
    tol = 1e-6 * max(float(np.ptp(v, axis=0).max()), 1e-9)
    return np.all(v[np.asarray(mesh.faces)][:, :, 2] <= zmin + tol, axis=1)


def sample_surface(
    mesh: trimesh.Trimesh,
    count: int = 100_000,
    seed: int = 0,
    drop_base: bool = False,
    reject: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    return_index: bool = False,
    exclude_faces: np.ndarray | None = None,
):
    """[count, 3] float32 area-weighted samples on ``mesh`` (seeded, deterministic).

    ``drop_base`` leaves out the faces of ``base_faces`` and ``exclude_faces`` [F] bool any others;
    ``reject(points [P, 3], face_index [P]) -> [P] bool`` drops samples (e.g. buried inside another body) and more
    are drawn until ``count`` remain. With ``return_index`` the face index [count] of each sample is returned too.
    """
    weight = np.asarray(mesh.area_faces, np.float64).copy()
    drop = np.zeros(len(weight), bool) if exclude_faces is None else np.asarray(exclude_faces, bool).copy()
    if drop_base:
        drop |= base_faces(mesh)
    if not drop.all():
        weight[drop] = 0.0
    pts, idx = [], []
    have, want, rnd = 0, count, 0
    while have < count:
        if rnd >= 50:
            raise ValueError(f"sample_surface: could not draw {count} samples ({have} kept after {rnd} rounds)")
        sub = int(np.random.SeedSequence([int(seed), rnd]).generate_state(1)[0])
        p, fi = trimesh.sample.sample_surface(mesh, int(want), face_weight=weight, seed=sub)
        if reject is not None:
            keep = ~np.asarray(reject(p, fi), bool)
            frac = max(keep.mean(), 0.02)
            p, fi = p[keep], fi[keep]
            want = int((count - have - len(p)) / frac * 1.1) + 64
        pts.append(p)
        idx.append(fi)
        have += len(p)
        rnd += 1
    points = np.concatenate(pts)[:count].astype(np.float32)
    if return_index:
        return points, np.concatenate(idx)[:count].astype(np.int64)
    return points


def fine_lattice(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fine surface voxels of ``points`` [P, 3]: (origin [3] float32, dims [3] int32, sorted unique keys [S] int64).

    The lattice starts half a voxel below the points' minimum, so faces at the extremes (the ground, outer walls)
    lie mid-voxel rather than on a voxel boundary; key of voxel (i, j, k) is ``i + nx * (j + ny * k)``."""
    origin = (points.min(0) - 0.5 * voxel).astype(np.float32)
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
    drop_base: bool = True,
    reject: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    meta: dict | None = None,
    exclude_faces: np.ndarray | None = None,
) -> Scene:
    """Build a Scene from a mesh that is already in the scene frame (metres, z-up). Albedo defaults to 0.7.

    Ground truth: ``num_samples`` area-weighted surface samples (``drop_base``: none on the faces lying in the ground
    plane, which no camera sees; ``reject``, ``exclude_faces``: see ``sample_surface``) and their fine voxels of edge
    ``fine_voxel_size`` metres.
    """
    if num_samples <= 0 or not fine_voxel_size > 0:
        raise ValueError(f"{name}: num_samples and fine_voxel_size must be > 0 (got {num_samples}, {fine_voxel_size})")
    from .readers import SceneError

    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(vertices).all():  # the simulator's brick map would index with them
        raise SceneError(f"{name}: {int((~np.isfinite(vertices)).any(1).sum())} of {len(vertices)} vertices are NaN "
                         "or infinite")
    faces = np.asarray(mesh.faces, dtype=np.int32)
    albedo = np.full(len(faces), 0.7, np.float32) if face_albedo is None else np.asarray(face_albedo, np.float32)
    if albedo.shape != (len(faces),):
        raise SceneError(f"{name}: face_albedo has shape {albedo.shape}, expected ({len(faces)},)")
    bad = ~((albedo >= 0.0) & (albedo <= 1.0))  # a reflectance is a fraction; NaN fails both tests
    if bad.any():
        raise SceneError(f"{name}: face_albedo must be in [0, 1]; {int(bad.sum())} faces are not (e.g. "
                         f"{albedo[bad][0]:g})")
    points = sample_surface(mesh, num_samples, seed, drop_base=drop_base, reject=reject, exclude_faces=exclude_faces)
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
        meta=dict(meta or {}),
    )
