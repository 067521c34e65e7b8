"""ScenePool: every scene uploaded once to one device (a wp.Mesh each, ground truth concatenated CSR-style, the
colours and textures on first use)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import warp as wp

from .kernels.camera import SceneColors
from .kernels.fine_lookup import FineLookup
from .kernels.grid import exact_reciprocal
from .scenes import Scene
from .scenes.scene import COLOR_MODES


def warp_device(device) -> wp.Device:
    """The Warp device of a name ("cpu", "cuda", "cuda:0"), a ``wp.Device`` or a ``torch.device`` (by its name)."""
    if device is not None and not isinstance(device, (str, wp.Device)):
        device = str(device)
    return wp.get_device(device)


class ScenePool:
    """All scenes of a simulator on one device. Built once; several simulators may share one pool.

    Attributes (warp arrays, S = number of scenes):
        meshes: list of ``wp.Mesh`` (kept alive here), ``mesh_ids`` [S] uint64; ``bvh``: the (constructor, leaf size)
            their BVHs were built with (``resolve_bvh_constructor``'s choice; None = Warp's default).
        face_albedo: [sum F] f32, ``face_normal`` [sum F] vec3 (``face_normals``), ``face_offset`` [S] i32 (first face
            of each scene).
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
        colors: the scenes' RGB (``Scene.color``) and all their textures in one ``kernels.camera.SceneColors``
            struct, uploaded on first access (only RGB simulators use it).
    """

    def __init__(self, scenes: Sequence[Scene], device="cpu", bvh_constructor: str | None = None,
                 bvh_leaf_size: int | None = None):
        scenes = list(scenes)
        if not scenes:
            raise ValueError("ScenePool needs at least one scene")
        self.scenes = scenes
        self.device = warp_device(device)
        bvh_constructor = resolve_bvh_constructor(bvh_constructor, self.device)
        self.bvh = (bvh_constructor, bvh_leaf_size)  # ``SimCfg.bvh_constructor``, ``SimCfg.bvh_leaf_size``
        mesh_args = _mesh_bvh_args(bvh_constructor, bvh_leaf_size)
        self.meshes = []
        for s in scenes:
            if len(s.faces) == 0:
                raise ValueError(f"scene {s.name!r} has no faces")
            if len(s.face_albedo) != len(s.faces):
                raise ValueError(f"scene {s.name!r}: {len(s.face_albedo)} albedo values for {len(s.faces)} faces")
            points = wp.array(np.asarray(s.vertices, np.float32), dtype=wp.vec3, device=self.device)
            indices = wp.array(np.asarray(s.faces, np.int32).reshape(-1), dtype=wp.int32, device=self.device)
            self.meshes.append(wp.Mesh(points=points, indices=indices, **mesh_args))
        self.mesh_ids = wp.array(np.array([m.id for m in self.meshes], np.uint64), dtype=wp.uint64, device=self.device)

        def offsets(counts):
            return np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)

        self.face_offset = self._i32(offsets([len(s.faces) for s in scenes])[:-1])
        self.face_albedo = self._f32(np.concatenate([np.asarray(s.face_albedo, np.float32) for s in scenes]))
        self.face_normal = wp.array(np.concatenate([face_normals(s.vertices, s.faces) for s in scenes]),
                                    dtype=wp.vec3, device=self.device)
        self.surf_offset = self._i32(offsets([len(s.surface_points) for s in scenes]))
        self.surf_points = wp.array(
            np.concatenate([np.asarray(s.surface_points, np.float32).reshape(-1, 3) for s in scenes]),
            dtype=wp.vec3,
            device=self.device,
        )
        # fine ground truth: a brick map per scene (4^3 voxels a brick) for O(1) hit -> voxel lookups
        tables, masks, bases, ranked, bdims = [], [], [], [], []
        for s in scenes:
            t, m, b, r, bd = brick_map(s.fine_voxels, s.fine_dims, name=s.name)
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
        fl.inv_size = self._f32(np.array([exact_reciprocal(s.fine_voxel_size) for s in scenes], np.float32))
        fl.dims = wp.array(
            np.stack([np.asarray(s.fine_dims, np.int32) for s in scenes]), dtype=wp.vec3i, device=self.device
        )
        fl.brick_dims = wp.array(np.stack(bdims), dtype=wp.vec3i, device=self.device)
        fl.brick_table = self._i32(np.concatenate(tables))
        fl.brick_table_offset = self._i32(offsets([len(t) for t in tables])[:-1])
        fl.brick_mask = wp.array(np.concatenate(masks + [np.zeros(1, np.uint64)]), dtype=wp.uint64, device=self.device)
        fl.brick_base = self._i32(np.concatenate(bases + [np.zeros(1, np.int32)]))
        fl.brick_offset = self._i32(offsets([len(m) for m in masks])[:-1])

        self._colors = None

    def __len__(self) -> int:
        return len(self.scenes)

    @property
    def colors(self) -> SceneColors:
        if self._colors is None:
            self._colors = self._upload_colors()
        return self._colors

    def _upload_colors(self) -> SceneColors:
        """Concatenate every scene's colours (a grey scene: its albedo in all three channels) and textures."""
        face, corner_rgb, corner_uv, face_tex, textures = [], [], [], [], []
        mode, corner_offset = [], []
        corners = {"vertex": 0, "texture": 0}
        for s in self.scenes:
            c = s.color
            if c is not None:
                _check_color(s.name, c, len(s.faces))
            m = "face" if c is None else c.mode
            mode.append(COLOR_MODES.index(m))
            face.append(np.repeat(np.asarray(s.face_albedo, np.float32)[:, None], 3, 1) if c is None else c.face_rgb)
            corner_offset.append(corners.get(m, 0))
            if m == "vertex":
                corner_rgb.append(c.corner_rgb.reshape(-1, 3))
            elif m == "texture":
                corner_uv.append(c.corner_uv.reshape(-1, 2))
                face_tex.append(np.where(c.face_texture >= 0, c.face_texture + len(textures), -1))
                textures += list(c.textures)
            if m in corners:
                corners[m] += len(s.faces)
        sizes = np.array([[t.shape[1], t.shape[0]] for t in textures] or [[1, 1]], np.int32)
        texels = [np.ascontiguousarray(t[..., :3], np.uint8).reshape(-1) for t in textures] or [np.zeros(3, np.uint8)]
        dev = self.device
        col = SceneColors()
        col.mode, col.face_offset, col.corner_offset = self._i32(mode), self.face_offset, self._i32(corner_offset)
        col.face_rgb = wp.array(np.concatenate(face).astype(np.float32), dtype=wp.vec3, device=dev)
        col.corner_rgb = wp.array(_stack(corner_rgb, 3), dtype=wp.vec3, device=dev)
        col.corner_uv = wp.array(_stack(corner_uv, 2), dtype=wp.vec2, device=dev)
        col.face_texture = self._i32(np.concatenate(face_tex) if face_tex else np.full(1, -1))
        col.tex_offset = self._i32(np.concatenate([[0], np.cumsum([len(t) for t in texels])[:-1]]))
        col.tex_size = wp.array(sizes, dtype=wp.vec2i, device=dev)
        col.texels = wp.array(np.concatenate(texels), dtype=wp.uint8, device=dev)
        return col

    def _i32(self, a):
        return wp.array(np.asarray(a, np.int32), dtype=wp.int32, device=self.device)

    def _f32(self, a):
        return wp.array(np.asarray(a, np.float32), dtype=wp.float32, device=self.device)

    @property
    def nbytes(self) -> int:
        """Device bytes of the concatenated arrays (not counting the BVHs)."""
        fl = self.fine_lookup
        arrays = [self.face_albedo, self.face_normal, self.surf_points, fl.brick_table, fl.brick_mask, fl.brick_base]
        arrays += [m.points for m in self.meshes]
        arrays += [m.indices for m in self.meshes]
        if self._colors is not None:
            c = self._colors
            arrays += [c.face_rgb, c.corner_rgb, c.corner_uv, c.face_texture, c.texels]
        return int(sum(a.capacity for a in arrays))


def face_normals(vertices, faces) -> np.ndarray:
    """[F, 3] float32 unit normals normalize(cross(b - a, c - a)) of the faces (a, b, c), in float32 as Warp's ray
    query computes its hit normal (zero for a degenerate face): the cast shades with this table, one load a hit in
    place of the query's three vertex loads."""
    p = np.asarray(vertices, np.float32)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    c = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    norm = np.sqrt((c * c).sum(1, dtype=np.float32))[:, None]
    return np.where(norm > 0, c / np.maximum(norm, np.float32(1e-30)), 0).astype(np.float32)


def _warp_has_cubql() -> bool:
    """This Warp builds cuBQL trees that answer point queries (the collision check): warp-lang >= 1.18, compiled
    with cuBQL."""
    if tuple(int(v) for v in wp.config.version.split(".")[:2]) < (1, 18):
        return False
    return bool(getattr(wp, "is_cubql_available", lambda: True)())


def resolve_bvh_constructor(constructor: str | None, device) -> str | None:
    """The BVH constructor a pool on ``device`` builds with: ``constructor`` if given; for None, "cubql" on CUDA
    (the fastest cast and collision check there, docs/performance.md row 7-gpu) when this Warp has it, and Warp's
    own default otherwise ("lbvh" on CUDA below 1.18, "sah" on the CPU)."""
    if constructor is None and wp.get_device(device).is_cuda and _warp_has_cubql():
        return "cubql"
    return constructor


def _mesh_bvh_args(constructor: str | None, leaf_size: int | None) -> dict:
    """``wp.Mesh`` keyword arguments for the BVH (none for Warp's defaults)."""
    if constructor == "cubql" and not _warp_has_cubql():
        raise ValueError(f"bvh_constructor 'cubql' needs warp-lang >= 1.18 built with cuBQL, got {wp.config.version}")
    args = {} if constructor is None else {"bvh_constructor": constructor}
    return args if leaf_size is None else {**args, "bvh_leaf_size": int(leaf_size)}


def _check_color(name: str, c, num_faces: int) -> None:
    """Raise a one-line ValueError when a scene's SurfaceColor does not fit its faces or its textures."""
    f = num_faces
    want = {"face_rgb": (f, 3), "corner_rgb": (f, 3, 3), "corner_uv": (f, 3, 2), "face_texture": (f,)}
    for key, shape in want.items():
        a = getattr(c, key)
        if a is not None and a.shape != shape:
            raise ValueError(f"scene {name!r}: color.{key} has shape {a.shape}, expected {shape}")
    if c.mode == "texture":
        if c.face_texture is None or (c.face_texture >= len(c.textures)).any():
            raise ValueError(f"scene {name!r}: color.face_texture must index its {len(c.textures)} textures")
        for t in c.textures:
            if t.ndim != 3 or t.shape[2] < 3 or t.dtype != np.uint8 or 0 in t.shape:
                raise ValueError(f"scene {name!r}: a texture must be [H, W, 3] uint8, got {t.shape} {t.dtype}")


def _stack(parts: list[np.ndarray], width: int) -> np.ndarray:
    """Concatenated [M, width] float32 rows (one zero row when there are none: a stand-in for the kernels)."""
    return np.concatenate(parts).astype(np.float32) if parts else np.zeros((1, width), np.float32)


def brick_map(keys, dims, brick: int = 4, name: str | None = None):
    """Brick map of the sorted fine voxel keys (``i + nx (j + ny k)``) of a lattice with ``dims``.

    Returns (table [nb] i32: -1 or occupied-brick ordinal, masks [B] u64, bases [B] i32, keys in index order [K]
    i64, brick dims [3] i32). Index order is (brick linear index, bit within the brick). ``name``: the scene, for
    the error message."""
    dims = np.asarray(dims, np.int64)
    if int(np.prod(dims)) >= 2**31:
        who = f"scene {name!r}: " if name is not None else ""
        raise ValueError(f"{who}fine lattice {tuple(int(d) for d in dims)} exceeds int32 keys "
                         f"({int(np.prod(dims))} voxels; use a coarser fine voxel size)")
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
