"""ScenePool: every scene uploaded once to one device (a wp.Mesh each, ground truth concatenated CSR-style)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import warp as wp

from .kernels.fine_lookup import FineLookup
from .scenes import Scene


class ScenePool:
    """All scenes of a simulator on one device. Built once; several simulators may share one pool.

    Attributes (warp arrays, S = number of scenes):
        meshes: list of ``wp.Mesh`` (kept alive here), ``mesh_ids`` [S] uint64.
        face_albedo: [sum F] f32, ``face_offset`` [S] i32 (first face of each scene).
        surf_points: [sum P] vec3 (scene frame), ``surf_offset`` [S + 1] i32.
        fine_lookup: the fine voxels (``Scene.fine_voxels``) in one ``kernels.fine_lookup.FineLookup`` struct: the
            lattice (``origin`` [S] vec3, ``size`` [S] f32, ``dims`` [S] vec3i) and a brick map of 4^3-voxel bricks
            per scene: ``brick_table`` (dense over the scene's bricks, ``brick_dims`` [S] vec3i, from
            ``brick_table_offset`` [S]): -1 or the ordinal of an occupied brick, whose ``brick_mask`` (u64, bit
            lx + 4 (ly + 4 lz)) and ``brick_base`` (i32, voxels in earlier bricks) sit at ``brick_offset`` [S] +
            ordinal. A voxel's index (its seen bit) is brick_base + the set mask bits below it;
            ``fine_keys_ranked[s]`` (host) maps index -> key.
        fine_offset: [S + 1] i32 (CSR counts of fine voxels).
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
        # fine ground truth: a brick map per scene (4^3 voxels a brick) for O(1) hit -> voxel lookups
        tables, masks, bases, ranked, bdims = [], [], [], [], []
        for s in scenes:
            t, m, b, r, bd = brick_map(s.fine_voxels, s.fine_dims)
            tables.append(t)
            masks.append(m)
            bases.append(b)
            ranked.append(r)
            bdims.append(bd)
        self.fine_counts = np.array([len(r) for r in ranked], np.int64)
        self.max_fine = int(self.fine_counts.max())
        self.fine_keys_ranked = ranked  # host: the fine voxel key of each seen-bit index, per scene
        self.fine_offset = self._i32(offsets(self.fine_counts))
        fl = self.fine_lookup = FineLookup()  # the one kernel argument of the fine lookup
        fl.origin = wp.array(
            np.stack([np.asarray(s.fine_origin, np.float32) for s in scenes]), dtype=wp.vec3, device=self.device
        )
        fl.size = self._f32(np.array([s.fine_voxel_size for s in scenes], np.float32))
        fl.dims = wp.array(
            np.stack([np.asarray(s.fine_dims, np.int32) for s in scenes]), dtype=wp.vec3i, device=self.device
        )
        fl.brick_dims = wp.array(np.stack(bdims), dtype=wp.vec3i, device=self.device)
        fl.brick_table = self._i32(np.concatenate(tables))
        fl.brick_table_offset = self._i32(offsets([len(t) for t in tables])[:-1])
        fl.brick_mask = wp.array(np.concatenate(masks + [np.zeros(1, np.uint64)]), dtype=wp.uint64, device=self.device)
        fl.brick_base = self._i32(np.concatenate(bases + [np.zeros(1, np.int32)]))
        fl.brick_offset = self._i32(offsets([len(m) for m in masks])[:-1])

    def __len__(self) -> int:
        return len(self.scenes)

    def _i32(self, a):
        return wp.array(np.asarray(a, np.int32), dtype=wp.int32, device=self.device)

    def _f32(self, a):
        return wp.array(np.asarray(a, np.float32), dtype=wp.float32, device=self.device)

    @property
    def nbytes(self) -> int:
        """Device bytes of the concatenated arrays (not counting the BVHs)."""
        fl = self.fine_lookup
        arrays = [self.face_albedo, self.surf_points, fl.brick_table, fl.brick_mask, fl.brick_base]
        arrays += [m.points for m in self.meshes]
        arrays += [m.indices for m in self.meshes]
        return int(sum(a.capacity for a in arrays))


def brick_map(keys, dims, brick: int = 4):
    """Brick map of the sorted fine voxel keys (``i + nx (j + ny k)``) of a lattice with ``dims``.

    Returns (table [nb] i32: -1 or occupied-brick ordinal, masks [B] u64, bases [B] i32, keys in index order [K]
    i64, brick dims [3] i32). Index order is (brick linear index, bit within the brick)."""
    dims = np.asarray(dims, np.int64)
    if int(np.prod(dims)) >= 2**31:
        raise ValueError(f"fine lattice {tuple(dims)} exceeds int32 keys")
    keys = np.unique(np.asarray(keys, np.int64))
    i, j, k = keys % dims[0], (keys // dims[0]) % dims[1], keys // (dims[0] * dims[1])
    bd = (dims + brick - 1) // brick
    bl = i // brick + bd[0] * (j // brick + bd[1] * (k // brick))
    bit = (i % brick + brick * (j % brick + brick * (k % brick))).astype(np.uint64)
    order = np.lexsort((bit, bl))
    keys, bl, bit = keys[order], bl[order], bit[order]
    ub, first = np.unique(bl, return_index=True)
    masks = np.bitwise_or.reduceat(np.left_shift(np.uint64(1), bit), first) if len(keys) else np.zeros(0, np.uint64)
    counts = np.diff(np.append(first, len(keys)))
    bases = (np.cumsum(counts) - counts).astype(np.int32)
    table = np.full(int(np.prod(bd)), -1, np.int32)
    table[ub] = np.arange(len(ub), dtype=np.int32)
    return table, masks.astype(np.uint64), bases, keys, bd.astype(np.int32)
