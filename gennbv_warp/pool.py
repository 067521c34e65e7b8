"""ScenePool: every scene uploaded once to one device (a wp.Mesh each, ground truth concatenated CSR-style)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import warp as wp

from .scenes import Scene


class ScenePool:
    """All scenes of a simulator on one device. Built once; several simulators may share one pool.

    Attributes (warp arrays, S = number of scenes):
        meshes: list of ``wp.Mesh`` (kept alive here), ``mesh_ids`` [S] uint64.
        face_albedo: [sum F] f32, ``face_offset`` [S] i32 (first face of each scene).
        surf_points: [sum P] vec3 (scene frame), ``surf_offset`` [S + 1] i32.
        fine_keys: [sum K] i32, each scene's sorted fine voxel keys, ``fine_offset`` [S + 1] i32.
        fine_origin: [S] vec3, ``fine_dims`` [S] vec3i, ``fine_size`` [S] f32.
        max_fine: the largest fine voxel count of a scene (sizes the per-env seen bit sets).
    """

    def __init__(self, scenes: Sequence[Scene], device: str = "cpu"):
        scenes = list(scenes)
        if not scenes:
            raise ValueError("ScenePool needs at least one scene")
        self.scenes = scenes
        self.device = wp.get_device(device)
        self.meshes = []
        for s in scenes:
            if len(s.faces) == 0:
                raise ValueError(f"scene {s.name!r} has no faces")
            if len(s.face_albedo) != len(s.faces):
                raise ValueError(f"scene {s.name!r}: {len(s.face_albedo)} albedo values for {len(s.faces)} faces")
            points = wp.array(np.asarray(s.vertices, np.float32), dtype=wp.vec3, device=self.device)
            indices = wp.array(np.asarray(s.faces, np.int32).reshape(-1), dtype=wp.int32, device=self.device)
            self.meshes.append(wp.Mesh(points=points, indices=indices))
        self.mesh_ids = wp.array(np.array([m.id for m in self.meshes], np.uint64), dtype=wp.uint64, device=self.device)

        def offsets(counts):
            return np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)

        self.face_offset = self._i32(offsets([len(s.faces) for s in scenes])[:-1])
        self.face_albedo = self._f32(np.concatenate([np.asarray(s.face_albedo, np.float32) for s in scenes]))
        self.surf_offset = self._i32(offsets([len(s.surface_points) for s in scenes]))
        self.surf_points = wp.array(
            np.concatenate([np.asarray(s.surface_points, np.float32).reshape(-1, 3) for s in scenes]),
            dtype=wp.vec3,
            device=self.device,
        )
        keys = []
        for s in scenes:
            if int(np.prod(np.asarray(s.fine_dims, np.int64))) >= 2**31:
                raise ValueError(f"scene {s.name!r}: fine lattice {tuple(s.fine_dims)} exceeds int32 keys")
            k = np.asarray(s.fine_voxels, np.int64)
            if k.size > 1 and np.any(np.diff(k) <= 0):
                k = np.unique(k)
            keys.append(k.astype(np.int32))
        self.fine_counts = np.array([len(k) for k in keys], np.int64)
        self.max_fine = int(self.fine_counts.max())
        self.fine_offset = self._i32(offsets(self.fine_counts))
        self.fine_keys = self._i32(np.concatenate(keys) if self.max_fine > 0 else np.zeros(1, np.int32))
        self.fine_origin = wp.array(
            np.stack([np.asarray(s.fine_origin, np.float32) for s in scenes]), dtype=wp.vec3, device=self.device
        )
        self.fine_dims = wp.array(
            np.stack([np.asarray(s.fine_dims, np.int32) for s in scenes]), dtype=wp.vec3i, device=self.device
        )
        self.fine_size = self._f32(np.array([s.fine_voxel_size for s in scenes], np.float32))

    def __len__(self) -> int:
        return len(self.scenes)

    def _i32(self, a):
        return wp.array(np.asarray(a, np.int32), dtype=wp.int32, device=self.device)

    def _f32(self, a):
        return wp.array(np.asarray(a, np.float32), dtype=wp.float32, device=self.device)

    @property
    def nbytes(self) -> int:
        """Device bytes of the concatenated arrays (not counting the BVHs)."""
        arrays = [self.face_albedo, self.surf_points, self.fine_keys] + [m.points for m in self.meshes]
        arrays += [m.indices for m in self.meshes]
        return int(sum(a.capacity for a in arrays))
